"""The same predictor served by LitServe: the peer `make performance` measures `aden serve` against.

The model, its loading, the project's decoding and the answer schema are the project's own (service/); only the
serving around them is LitServe's: its HTTP stack (uvicorn with uvloop and httptools), its inference worker process
and its batching (one worker, a 5 ms window, at most 3 sets a batch: the issue's configuration). It answers
POST /v1/poses with the same multipart form (images, top_k) and the same JSON as `aden serve`, so `aden loadtest`
drives both alike; it has none of the service's limits, deadlines, metrics or drain.

    python -m perf.litserve_peer --port 8100 [--checkpoint PATH] [--threads 2]
"""

# No `from __future__ import annotations`: LitServe compares decode_request's annotation with fastapi.Request itself.

import argparse
import time
from typing import Any

import litserve as ls  # the bench extra
import torch
from fastapi import Request

from service.decoding import prepare_image
from service.engine import PoseAnswer, Timing, first_k
from service.schemas import poses_response
from service.server import load_model
from service.settings import ServiceSettings

MAX_BATCH_SETS = 3
BATCH_TIMEOUT_S = 0.005


class PeerPoseAPI(ls.LitAPI):
    """Decoding, batching and the model call in LitServe's worker process; the HTTP server in its own."""

    def __init__(self, settings: ServiceSettings, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.settings = settings

    def setup(self, device: str) -> None:
        torch.set_num_threads(self.settings.resolved_threads())
        self.predictor, self.info = load_model(self.settings)
        size = self.info.image_size
        crops, params = torch.zeros(2, 3, size, size, dtype=torch.uint8), torch.tensor([[0.0, 0.0, 2.0]] * 2)
        for sets in (1, 2):  # the warm-up `aden serve` runs
            self.predictor.predict_prepared([(crops, params)] * sets, top_k=1)

    def decode_request(self, request: Request) -> dict:  # type: ignore[override]
        """`request` is the parsed multipart form: LitServe reads it when the annotation is Request."""
        started = time.monotonic()
        files = request.getlist("images")
        top_k = int(request.get("top_k") or self.settings.default_top_k)
        size, max_pixels = self.info.image_size, self.settings.max_image_pixels
        prepared = [prepare_image(f.file.read(), None, size, max_pixels, i) for i, f in enumerate(files)]
        crops, params = torch.stack([c for c, *_ in prepared]), torch.stack([p for _, p, _ in prepared])
        return {"crops": crops, "params": params, "top_k": top_k, "preprocess_s": time.monotonic() - started}

    def batch(self, inputs: list[dict]) -> list[dict]:
        return inputs  # sets of different N do not stack: predict_prepared takes the list

    def predict(self, batch: list[dict]) -> list[dict]:
        started = time.monotonic()
        top_k = max(item["top_k"] for item in batch)
        results = self.predictor.predict_prepared([(item["crops"], item["params"]) for item in batch], top_k)
        inference_s = time.monotonic() - started
        pairs = zip(batch, results, strict=True)
        return [{**item, "images": images, "inference_s": inference_s} for item, images in pairs]

    def unbatch(self, output: list[dict]) -> list[dict]:
        return output

    def encode_response(self, output: dict) -> dict:
        images = [first_k(image, output["top_k"]) for image in output["images"]]
        timing = Timing(0.0, output["preprocess_s"], output["inference_s"], 0.0)
        answer = PoseAnswer("", images, timing, 1, len(images))
        return poses_response(answer, self.info).model_dump(mode="json")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=8100)
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args(argv)
    overrides = {k: v for k, v in {"checkpoint": args.checkpoint, "threads": args.threads}.items() if v is not None}
    settings = ServiceSettings(**overrides)
    api = PeerPoseAPI(settings, max_batch_size=MAX_BATCH_SETS, batch_timeout=BATCH_TIMEOUT_S, api_path="/v1/poses")
    server = ls.LitServer(api, accelerator="cpu", workers_per_device=1, timeout=60)
    server.run(host="127.0.0.1", port=args.port, generate_client_file=False)


if __name__ == "__main__":
    main()

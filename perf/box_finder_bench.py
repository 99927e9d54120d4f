"""`aden box-finder-bench`: what finding the boxes costs beside the served forward, two ways.

Nine JPEGs of 640 x 480 (real photos, perf/photos.py).
- In one process, as the service prepares them: the nine through service/decoding.py's prepare_image in a pool of
  the service's decode threads (its count, its nice value), sent without boxes (the finder runs: a small preview
  decode, the finder, the crop's decode) and with the boxes it found (no finder, the same crops), and the served
  forward for the nine crops (the checkpoint as `aden serve` loads it: its runtime and precision), alternating round
  by round: the finder's cost is the difference of the two preparations, against the forward.
- Served: `aden serve` on loopback, the nine sent alternately without boxes and with the boxes it found: what the
  finder adds to the server's own preprocess_seconds, against its inference_seconds.
Medians over the rounds.
"""

from __future__ import annotations

import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from model.box_finder.runtime import BoxFinder

PHOTOS = 9
SIZE = (640, 480)


def _photos() -> list[bytes]:
    from perf.photos import jpeg_views

    return jpeg_views(PHOTOS, *SIZE)


def bench(finder_path: Path, checkpoint: Path, rounds: int = 30) -> dict:
    from service.decode_threads import init_decode_thread
    from service.decoding import prepare_image
    from service.server import load_model
    from service.settings import ServiceSettings

    settings = ServiceSettings(checkpoint=checkpoint)
    torch.set_num_threads(settings.resolved_threads())
    predictor, info = load_model(settings)
    finder = BoxFinder(finder_path)
    photos = _photos()
    workers = settings.resolved_preprocess_workers()
    pool = ThreadPoolExecutor(workers, initializer=init_decode_thread, initargs=(settings.preprocess_nice,))

    def prepare(boxes, with_finder):
        jobs = [
            pool.submit(prepare_image, data, box, info.image_size, settings.max_image_pixels, i, with_finder)
            for i, (data, box) in enumerate(zip(photos, boxes, strict=True))
        ]
        return [job.result() for job in jobs]

    prepared = prepare([None] * PHOTOS, finder)
    found_boxes = [photo.box.box for photo in prepared]
    crops = torch.stack([photo.crop for photo in prepared])
    params = torch.stack([photo.params for photo in prepared])
    jobs = {
        "found": lambda: prepare([None] * PHOTOS, finder),
        "sent": lambda: prepare(found_boxes, None),
        "forward": lambda: predictor.predict_prepared([(crops, params)], top_k=5),
    }
    times: dict[str, list[float]] = {name: [] for name in jobs}
    try:
        for round_ in range(rounds + 3):
            for name, job in jobs.items():
                started = time.perf_counter()
                job()
                if round_ >= 3:  # the first rounds warm the caches
                    times[name].append(time.perf_counter() - started)
    finally:
        pool.shutdown()
    ms = {name: 1000 * statistics.median(values) for name, values in times.items()}
    added = ms["found"] - ms["sent"]
    return {
        "photos": PHOTOS,
        "photo_size": list(SIZE),
        "rounds": rounds,
        "decode_threads": workers,
        "prepare_ms_median": {"found": ms["found"], "sent": ms["sent"]},
        "finder_ms_median": added,
        "forward_ms_median": ms["forward"],
        "finder_share_of_forward": added / ms["forward"],
        "finder_runtime": finder.runtime,
        "model_runtime": info.runtime,
        "model_precision": info.precision,
        "torch_threads": torch.get_num_threads(),
        "finder_threads": 1,
        "spread_ms": {k: [1000 * float(np.percentile(v, q)) for q in (10, 90)] for k, v in times.items()},
        "finder_precision": finder.precision,
    }


def bench_served(rounds: int = 30) -> dict:
    """`aden serve` on loopback: preprocess and inference medians with the finder (no boxes sent) and without it
    (the found boxes sent), alternating request by request."""
    from perf.local_servers import LocalServer
    from service.client import RestClient

    photos = _photos()
    server = LocalServer([])
    try:
        server.wait_ready()
        with RestClient(server.url) as client:
            boxes = [image.box for image in client.estimate(photos, top_k=1).images]
            kinds = {"found": None, "sent": boxes}
            times: dict[str, dict[str, list[float]]] = {k: {"preprocess": [], "inference": []} for k in kinds}
            for round_ in range(rounds + 3):
                for kind, sent in kinds.items():
                    timing = client.estimate(photos, boxes=sent, top_k=1).timing
                    if round_ >= 3:  # the first rounds warm the server's caches
                        times[kind]["preprocess"].append(timing.preprocess_s)
                        times[kind]["inference"].append(timing.inference_s)
    finally:
        server.stop()
    ms = {k: {part: 1000 * statistics.median(v) for part, v in parts.items()} for k, parts in times.items()}
    added = ms["found"]["preprocess"] - ms["sent"]["preprocess"]
    return {
        "rounds": rounds,
        "ms_median": ms,
        "finder_added_preprocess_ms": added,
        "finder_added_share_of_inference": added / ms["sent"]["inference"],
    }


def configure(parser) -> None:
    from model.checkpoint import SHIPPED_CHECKPOINT, SHIPPED_FINDER

    parser.add_argument("--finder", type=Path, default=SHIPPED_FINDER)
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--out", type=Path, required=True)


def run(args) -> int:
    import json

    from model.hardware import describe_hardware

    figures = bench(args.finder, args.checkpoint, args.rounds)
    figures["served"] = bench_served(args.rounds)
    figures["command"] = args.command_line
    figures["hardware"] = describe_hardware()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(figures, indent=2) + "\n")
    print(json.dumps(figures, indent=2))
    return 0

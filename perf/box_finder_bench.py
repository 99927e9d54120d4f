"""`aden box-finder-bench`: what finding the boxes costs beside the served forward, two ways.

Nine JPEGs of 640 x 480 (real photos, perf/photos.py).
- In one process: decoded once as the service decodes them; then, alternating round by round, the finder on the
  nine (its thumbnails, its network, its box, one after another on one thread) and the served forward for the nine
  crops (the checkpoint as `aden serve` loads it: its runtime and precision). The finder runs right after a forward,
  as in the service, whose forward evicts its weights from the caches (it ran twice as fast alone, measured here).
- Served: `aden serve` on loopback, the nine sent alternately without boxes (the finder runs in the decode threads)
  and with the boxes it found (no finder, the same crops): what the finder adds to the server's own
  preprocess_seconds, against its inference_seconds.
Medians over the rounds.
"""

from __future__ import annotations

import io
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from model.box_finder.runtime import BoxFinder
from model.photo_crop import crop_upright, load_upright, to_rgb

PHOTOS = 9
SIZE = (640, 480)


def _photos() -> list[bytes]:
    from perf.photos import jpeg_views

    return jpeg_views(PHOTOS, *SIZE)


def bench(finder_path: Path, checkpoint: Path, rounds: int = 30) -> dict:
    from service.server import load_model
    from service.settings import ServiceSettings

    settings = ServiceSettings(checkpoint=checkpoint)
    torch.set_num_threads(settings.resolved_threads())
    predictor, info = load_model(settings)
    finder = BoxFinder(finder_path)
    decoded = []
    for data in _photos():
        with Image.open(io.BytesIO(data)) as image:
            upright = load_upright(image, None, info.image_size)
            decoded.append((to_rgb(upright.image).copy(), upright))
    crops = torch.stack([crop_upright(u, info.image_size)[0] for _, u in decoded])
    params = torch.stack([crop_upright(u, info.image_size)[1] for _, u in decoded])

    def find_all() -> None:
        for rgb, upright in decoded:
            finder.find(rgb, upright.width, upright.height)

    def forward() -> None:
        predictor.predict_prepared([(crops, params)], top_k=5)

    for _ in range(3):
        find_all()
        forward()
    times: dict[str, list[float]] = {"finder": [], "forward": []}
    for _ in range(rounds):
        for name, job in (("finder", find_all), ("forward", forward)):
            started = time.perf_counter()
            job()
            times[name].append(time.perf_counter() - started)
    finder_ms = 1000 * statistics.median(times["finder"])
    forward_ms = 1000 * statistics.median(times["forward"])
    return {
        "photos": PHOTOS,
        "photo_size": list(SIZE),
        "rounds": rounds,
        "finder_ms_median": finder_ms,
        "forward_ms_median": forward_ms,
        "finder_share_of_forward": finder_ms / forward_ms,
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

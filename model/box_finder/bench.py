"""`aden box-finder bench`: what finding the boxes costs beside the served forward, measured in one process.

Nine JPEGs of 640 x 480 (real photos, scikit-image's), decoded once as the service decodes them; then, alternating
round by round, the finder on the nine (its thumbnails, its network, its box: what each decode thread adds for a
photo sent without a box, summed over the nine as if one thread did them all) and the served forward for the nine
crops (the checkpoint as `aden serve` loads it: its runtime and precision). Medians over the rounds.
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
    from skimage import data as skdata

    sources = [skdata.astronaut(), skdata.chelsea(), skdata.coffee(), skdata.rocket(), skdata.motorcycle_left()]
    out = []
    for i in range(PHOTOS):
        image = Image.fromarray(sources[i % len(sources)]).resize(SIZE)
        if i >= len(sources):
            image = image.transpose(Image.Transpose.FLIP_LEFT_RIGHT)
        buffer = io.BytesIO()
        image.save(buffer, format="JPEG", quality=90)
        out.append(buffer.getvalue())
    return out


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
    }

"""What the modes cost a request: model/modes.py's grouping and masses on a checkpoint's real outputs for sets of
N photos, against the model's forward on the same set, at the raw softmax and at the checkpoint's temperature (a
flatter softmax leaves more hypotheses ungrouped for longer). Writes JSON for model/reports/calibration.py.

    python experiments/modes_cost.py --checkpoint model/weights/aden_cpu.safetensors --out runs/calibration/cost.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import torch
from PIL import Image
from skimage import data as skdata

from model.hardware import describe_hardware
from model.inference import PosePredictor
from model.modes import image_modes, mass_within
from model.portable_paths import portable


def photos(count: int) -> list[Image.Image]:
    """Real photos (scikit-image's), cycled and mirrored so that a set of 10 holds 10 different crops."""
    base = [skdata.chelsea(), skdata.coffee(), skdata.astronaut(), *skdata.stereo_motorcycle()[:2]]
    images = [Image.fromarray(a) for a in base]
    images += [image.transpose(Image.Transpose.FLIP_LEFT_RIGHT) for image in images]
    return [images[k % len(images)] for k in range(count)]


def timed(job, repeats: int) -> float:
    """The median of `repeats` runs, in milliseconds."""
    samples = []
    for _ in range(repeats):
        started = time.perf_counter()
        job()
        samples.append(1000 * (time.perf_counter() - started))
    return statistics.median(samples)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--views", type=int, nargs="+", default=[2, 5, 10])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    predictor = PosePredictor.from_checkpoint(args.checkpoint)
    rows = []
    for views in args.views:
        prepared = [predictor.prepare(photo) for photo in photos(views)]
        crops, params = torch.stack([c for c, _ in prepared]), torch.stack([p for _, p in prepared])
        with torch.inference_mode():
            forward_ms = timed(lambda c=crops, p=params: predictor.forward(c[None], p[None]), args.repeats)
            outputs = predictor.forward(crops[None], params[None])
        for temperature in sorted({1.0, predictor.temperature}):
            probabilities = torch.softmax(outputs["pred_logits"][0, 1:].float() / temperature, -1)
            q, r, t = (outputs[k][0, 1:].float() for k in ("pred_quaternions", "pred_rotations", "pred_translations"))
            found = image_modes(q, r, t, probabilities)

            def modes_and_masses(q=q, r=r, t=t, p=probabilities) -> None:
                image_modes(q, r, t, p)
                mass_within(q, p)

            rows.append(
                {
                    "views": views,
                    "hypotheses": int(probabilities.shape[-1]),
                    "temperature": temperature,
                    "forward_ms": forward_ms,
                    "modes_ms": timed(modes_and_masses, args.repeats),
                    "modes_per_image": [len(m) for m in found],
                }
            )
            print(json.dumps(rows[-1]), file=sys.stderr)
    record = {
        "command": portable("python " + " ".join(sys.argv)),
        "checkpoint": str(args.checkpoint),
        "threads": torch.get_num_threads(),
        "hardware": describe_hardware(),
        "torch": torch.__version__,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

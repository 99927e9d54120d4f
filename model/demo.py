"""`aden demo`: the model on real photos, printed as a table of ranked pose hypotheses per image."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
from PIL import Image

from model.checkpoint import SHIPPED_CHECKPOINT
from model.geometry import CAMERA_CONVENTION
from model.inference import PosePredictor

log = logging.getLogger("aden.demo")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="*", type=Path, help="2-10 photos of one object (default: a stereo pair)")
    parser.add_argument("--checkpoint", type=Path, default=None, help="safetensors checkpoint (default: shipped)")
    parser.add_argument("--preset", default=None, help="an untrained preset instead of a checkpoint (default: cpu)")
    parser.add_argument("--top-k", type=int, default=3, help="hypotheses to print per image")


def default_photos() -> list[Image.Image]:
    """scikit-image's Middlebury motorcycle stereo pair: two real photos of one object."""
    from skimage import data

    left, right, _ = data.stereo_motorcycle()
    return [Image.fromarray(left), Image.fromarray(right)]


def load_predictor(checkpoint: Path | None, preset: str | None) -> tuple[PosePredictor, str]:
    if checkpoint is not None and preset is not None:
        raise SystemExit("error: give --checkpoint or --preset, not both")
    if preset is None:
        path = checkpoint or SHIPPED_CHECKPOINT
        if path.is_file():
            return PosePredictor.from_checkpoint(path), f"checkpoint {path}"
        if checkpoint is not None:
            raise SystemExit(f"error: checkpoint {checkpoint} not found")
        preset = "cpu"
    return PosePredictor.from_preset(preset), f"preset {preset!r} with UNTRAINED heads"


def format_poses(poses, top_k: int) -> str:
    lines = [f"{'image':>5} {'rank':>4} {'prob':>7}  {'quaternion xyzw':<33} {'translation':<26} {'angle':>6}"]
    for index, image in enumerate(poses, start=1):
        for rank in range(min(top_k, len(image.probabilities))):
            q = image.quaternions[rank].numpy()
            t = image.translations[rank].numpy()
            angle = np.degrees(2 * np.arccos(min(1.0, abs(float(q[3])))))
            lines.append(
                f"{index:>5} {rank + 1:>4} {float(image.probabilities[rank]):7.4f}  "
                f"{np.array2string(q, precision=3, suppress_small=True):<33} "
                f"{np.array2string(t, precision=3, suppress_small=True):<26} {angle:6.1f}"
            )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    photos = [Image.open(p) for p in args.images] if args.images else default_photos()
    if not 2 <= len(photos) <= 10:
        raise SystemExit(f"error: give 2-10 photos, got {len(photos)}")
    predictor, source = load_predictor(args.checkpoint, args.preset)
    poses = predictor.predict(photos, top_k=args.top_k)
    print(f"model: {source}; M = {predictor.config.num_hypotheses} hypotheses per image")
    print(f"convention: {CAMERA_CONVENTION}")
    print(format_poses(poses, args.top_k))
    return 0

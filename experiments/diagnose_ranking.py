"""Why top-1 fails: does the generator condition on the images, and does the discriminator rank its samples?

Runs a checkpoint on training sets drawn from a stem cache (see `aden train --stem-blocks`) and prints:
- how far one query's hypothesis moves between two different images (0 deg: the generator ignores them),
- the best of the M hypotheses and how many lie within 20 deg of the truth (uniform samples: about 1.1),
- the top-1 error when the discriminator ranks them, and when a KDE of the samples does.

    python experiments/diagnose_ranking.py CHECKPOINT... --cache data/cache/stem_cpu_18x3_seed0.safetensors

A checkpoint trained from a cache of k blocks needs that cache (its later blocks were trained): give one
`--cache` for all checkpoints, or one per checkpoint in the same order.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import torch

from model.checkpoint import load_checkpoint
from model.density import kde_log_density
from model.geometry import geodesic_distance
from model.hardware import provenance_line
from model.training.feature_cache import StemCache
from model.training.sources import CachedStemSource


def uniform_share_within(degrees: float) -> float:
    """Share of SO(3) within `degrees` of a rotation, for uniform samples: (r - sin r) / pi."""
    r = math.radians(degrees)
    return (r - math.sin(r)) / math.pi


@torch.inference_mode()
def diagnose(checkpoint: str, cache: StemCache, sets: int, views: int, seed: int) -> dict[str, float]:
    model = load_checkpoint(checkpoint)
    batch = CachedStemSource(cache, sets, (views, views), seed).sample(views)
    outputs = model(batch["images"], batch["crop_params"], batch["mask"], cache.stem_blocks)
    rotations, truth = outputs["pred_rotations"], batch["rotations"]
    errors = geodesic_distance(rotations, truth.unsqueeze(2)).rad2deg()[:, 1:]  # non-reference images
    top1 = errors.gather(-1, outputs["pred_logits"][:, 1:].argmax(-1, keepdim=True)).squeeze(-1)
    distances = geodesic_distance(rotations.unsqueeze(3), rotations.unsqueeze(2))  # (B, N, M, M)
    kde_top1 = errors.gather(-1, kde_log_density(distances, 0.13)[:, 1:].argmax(-1, keepdim=True)).squeeze(-1)
    m = rotations.shape[2]
    images = rotations[:, 1:].reshape(-1, m, 3, 3)  # every non-reference image, each with its M hypotheses
    between = geodesic_distance(images[:-1], images[1:]).rad2deg()  # query m in one image vs in the next
    return {
        "same_query_between_images_deg": between.median().item(),
        "best_of_m_deg": errors.min(-1).values.mean().item(),
        "hypotheses_within_20deg": (errors < 20).float().sum(-1).mean().item(),
        "uniform_within_20deg": m * uniform_share_within(20.0),
        "discriminator_top1_deg": top1.mean().item(),
        "discriminator_top1_acc15": 100 * (top1 < 15).float().mean().item(),
        "kde_top1_deg": kde_top1.mean().item(),
        "kde_top1_acc15": 100 * (kde_top1 < 15).float().mean().item(),
        "images": top1.numel(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--cache", nargs="+", required=True, help="one stem cache, or one per checkpoint")
    parser.add_argument("--sets", type=int, default=32)
    parser.add_argument("--views", type=int, default=5)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--markdown", type=Path, default=None, help="also write the figures as a markdown table")
    args = parser.parse_args()
    if len(args.cache) not in (1, len(args.checkpoints)):
        parser.error(f"give 1 --cache or {len(args.checkpoints)} (one per checkpoint), not {len(args.cache)}")
    caches = args.cache * len(args.checkpoints) if len(args.cache) == 1 else args.cache
    rows, loaded_path, cache = [], None, None
    for checkpoint, cache_path in zip(args.checkpoints, caches, strict=True):
        if cache_path != loaded_path:  # one cache in memory at a time (each ~1 GB)
            loaded_path, cache = cache_path, StemCache.load(cache_path)
        torch.manual_seed(0)
        figures = diagnose(checkpoint, cache, args.sets, args.views, args.seed)
        rows.append({"checkpoint": checkpoint, "stem cache": Path(cache_path).name, **figures})
        print(json.dumps(rows[-1]))
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(markdown(rows, " ".join(sys.argv)))


def markdown(rows: list[dict], command: str) -> str:
    keys = [k for k in rows[0] if k != "checkpoint"]
    lines = [
        "# Ranking diagnosis",
        "",
        "Written by `experiments/diagnose_ranking.py`; do not edit by hand. Training sets from the stem cache, "
        "non-reference images only.",
        "",
        "| figure | " + " | ".join(f"`{r['checkpoint']}`" for r in rows) + " |",
        "|---" * (len(rows) + 1) + "|",
    ]
    for key in keys:
        lines.append(
            f"| {key} | "
            + " | ".join(f"{r[key]:.2f}" if isinstance(r[key], float) else str(r[key]) for r in rows)
            + " |"
        )
    lines += [
        "",
        provenance_line(f"python {command}"),
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()

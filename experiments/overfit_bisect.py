"""Bisects the training recipe between a stripped probe that memorises pose and the full recipe that did not.

Every arm trains the project's own modules (ADen's fusion transformer and generator with M = 1, the pose
regression objective of `ADenCriterion`) on the cached MobileNetV2 stem of a CO3D root's training split, and
scores the training split (evaluation crops) with the project's geodesic error. The base arm is the probe of
issue 16 (frozen pooled features, standardised, evaluation crops, N = 2, batch 64); each other arm changes one
setting towards the full recipe, so the table shows which change breaks learning.

    python experiments/overfit_bisect.py --data data/duck24 --cache data/cache/duck24_stem14x3.safetensors \
        --arms base reference reference-smooth raw nmax8 nmax8-refcat --steps 600 --json runs/bisect/stage1.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from model.aden import ADen
from model.config import LossConfig, get_preset
from model.criterion import ADenCriterion
from model.data.cameras import normalize_cameras
from model.data.co3d import CO3DDataset
from model.geometry import geodesic_distance
from model.training.feature_cache import StemCache, build_stem_cache


@dataclass(frozen=True)
class Arm:
    name: str
    n_max: int = 2
    jitter: bool = False  # jittered cached crops (variants 1..) instead of the evaluation crop
    trainable_blocks: bool = False  # run (and train) the backbone blocks after the stem, as the full recipe
    bf16: bool = False
    batch_size: int = 64
    standardise: bool = True  # per-channel standardised pooled features before the fusion
    lr: float = 3e-4
    reference_loss: bool = False  # image 1's (identity) pose in the loss too, as LossConfig's default
    smooth: bool = False  # the generator's distances Huber-smoothed below 5 deg / 0.05 (LossConfig.smooth_below_*)
    reference_concat: bool = False  # ModelConfig.reference_concat


BASE = Arm("base")
ARMS = {
    "base": BASE,
    "nmax10": replace(BASE, name="nmax10", n_max=10),
    "jitter": replace(BASE, name="jitter", jitter=True),
    "trainable": replace(BASE, name="trainable", trainable_blocks=True),
    "bf16": replace(BASE, name="bf16", bf16=True),
    "batch16": replace(BASE, name="batch16", batch_size=16),
    "raw": replace(BASE, name="raw", standardise=False),
    "lr1e-4": replace(BASE, name="lr1e-4", lr=1e-4),
    "reference": replace(BASE, name="reference", reference_loss=True),
    "reference-smooth": replace(BASE, name="reference-smooth", reference_loss=True, smooth=True),
    "smooth": replace(BASE, name="smooth", smooth=True),
    "nmax8": replace(BASE, name="nmax8", n_max=8),
    "nmax8-refcat": replace(BASE, name="nmax8-refcat", n_max=8, reference_concat=True),
}


def load_cache(data: Path, cache_path: Path, model: ADen, stem_blocks: int, variants: int) -> StemCache:
    if cache_path.is_file():
        return StemCache.load(cache_path)
    dataset = CO3DDataset(data, None, "train", model.config.image_size, (2, 10), jitter=True)
    cache = build_stem_cache(dataset, model, stem_blocks, variants, seed=0)
    cache_path.parent.mkdir(parents=True, exist_ok=True)
    cache.save(cache_path)
    return cache


@torch.no_grad()
def frozen_features(model: ADen, cache: StemCache) -> torch.Tensor:
    """(V, F, 1280) pooled features: the rest of the ImageNet backbone run once on every cached stem map."""
    model.eval()
    out = []
    for v in range(cache.num_variants):
        maps = cache.maps[v].float()
        out.append(torch.cat([model.backbone(chunk, cache.stem_blocks) for chunk in maps.split(256)]))
    return torch.stack(out)


def sample(cache: StemCache, rng: np.random.Generator, batch_size: int, n: int, jitter: bool):
    """Indices (B, n) of frames and of crop variants, and the normalised ground truth R (B, n, 3, 3), t (B, n, 3)."""
    frames, variants, rotations, translations = [], [], [], []
    for s in rng.integers(0, len(cache.sequence_ranges), size=batch_size):
        lo, hi = cache.sequence_ranges[s]
        ids = lo + rng.choice(hi - lo, size=n, replace=False)
        var = rng.integers(1, cache.num_variants, size=n) if jitter else np.zeros(n, dtype=int)
        r, t, _, _ = normalize_cameras(cache.rotations[ids], cache.translations[ids])
        frames.append(ids)
        variants.append(var)
        rotations.append(r.float())
        translations.append(t.float())
    indices = torch.as_tensor(np.stack(frames)), torch.as_tensor(np.stack(variants))
    return *indices, torch.stack(rotations), torch.stack(translations)


def run_arm(arm: Arm, cache: StemCache, pooled: torch.Tensor, steps: int, seed: int) -> dict:
    torch.manual_seed(seed)
    model = ADen(get_preset("cpu").model.replace(num_hypotheses=1, reference_concat=arm.reference_concat))
    for p in model.backbone.parameters():
        p.requires_grad_(arm.trainable_blocks)
    for p in model.backbone.net.features[: cache.stem_blocks].parameters():
        p.requires_grad_(False)
    flat = pooled.flatten(0, 1)
    mean, std = flat.mean(0), flat.std(0) + 1e-3
    smoothing = {"smooth_below_deg": 5.0, "smooth_below_translation": 0.05} if arm.smooth else {}
    criterion = ADenCriterion(LossConfig("regression", include_reference_image=arm.reference_loss, **smoothing))
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=arm.lr)
    rng = np.random.default_rng(seed)

    def features(frames, variants, train: bool):
        if arm.trainable_blocks:
            maps = cache.maps[variants.flatten(), frames.flatten()].float()
            with torch.set_grad_enabled(train):
                f = model.backbone(maps, cache.stem_blocks)
            f = f.view(*frames.shape, -1)
        else:
            f = pooled[variants, frames]
        return (f - mean) / std if arm.standardise else f

    def forward(frames, variants, train: bool):
        crops = cache.crop_params[variants, frames]
        mask = torch.ones(frames.shape, dtype=torch.bool)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=arm.bf16):
            g = model.fuse(features(frames, variants, train), crops, mask)
            return model.heads(g)

    eval_sets = sample(cache, np.random.default_rng(1), 256, 2, jitter=False)
    history, started = [], time.time()
    model.train()
    for step in range(1, steps + 1):
        n = int(rng.integers(2, arm.n_max + 1))
        frames, variants, rotations, translations = sample(cache, rng, arm.batch_size, n, arm.jitter)
        outputs = forward(frames, variants, train=True)
        mask = torch.ones(frames.shape, dtype=torch.bool)
        batch = {"rotations": rotations, "translations": translations, "mask": mask}
        loss = criterion(model, outputs, batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.float().backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optimizer.step()
        if step % max(1, steps // 4) == 0 or step == steps:
            model.eval()
            with torch.no_grad():
                out = forward(eval_sets[0], eval_sets[1], train=False)
            model.train()
            err = geodesic_distance(out["pred_rotations"][:, 1, 0].float(), eval_sets[2][:, 1]).rad2deg()
            row = {"step": step, "acc15": float((err < 15).float().mean() * 100), "median_deg": float(err.median()),
                   "seconds": round(time.time() - started, 1)}  # fmt: skip
            history.append(row)
            print(f"{arm.name:12s} step {step:5d}: train-pair Acc@15 {row['acc15']:5.1f} % "
                  f"median {row['median_deg']:6.1f} deg ({row['seconds']:.0f} s)", flush=True)  # fmt: skip
    return {"arm": arm.__dict__, "history": history}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--cache", type=Path, required=True, help="stem cache of the training split (built if absent)")
    parser.add_argument("--stem-blocks", type=int, default=14)
    parser.add_argument("--variants", type=int, default=3)
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=sorted(ARMS))
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.manual_seed(0)
    cache = load_cache(args.data, args.cache, ADen(get_preset("cpu").model), args.stem_blocks, args.variants)
    pooled = frozen_features(ADen(get_preset("cpu").model), cache)
    results = [run_arm(ARMS[name], cache, pooled, args.steps, args.seed) for name in args.arms]
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        command = "python " + " ".join(sys.argv)
        summary = {"data": str(args.data), "steps": args.steps, "command": command, "results": results}
        args.json.write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()

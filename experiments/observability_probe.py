"""Can the relative pose of two views be read from frozen ImageNet features of the crops? A probe (issue 17's
"evidence that the pose is observable", issue 16's question of what the frozen trunk can see).

    python experiments/observability_probe.py --data data/render-v2-sample \
        --train-cache data/cache/v2sample_stem19x3.safetensors \
        --test-cache data/cache/v2sample_test_stem19x1.safetensors --out docs/learning/observability_probe.json

The relative rotation of an ordered pair of frames (i, j) is classified among A anchors: training pairs'
rotations chosen by farthest-point sampling, each training pair labelled with its nearest anchor. A small MLP
reads the two crops' backbone features (the whole MobileNetV2, frozen, from a stem cache of 19 blocks) and
predicts the anchor; the predicted rotation is the anchor's. Two inputs, one change apart:

- pooled: each crop's 1280 channels averaged over its spatial map (what the paper's fusion sees), standardised;
- spatial: each crop's 5x5 map, its channels reduced by PCA (fitted on training patches) to 64, flattened, so
  the layout (left from right) survives.

Caches of experiments/reduced_cache.py (whole data-v2 splits, maps already projected onto the same basis) are read
as they are; their pooled input is then the mean of the 64 projected channels.

Scored on held-out objects (the test split, evaluation crops), well-posed and symmetric apart, against the
identity prior, the best constant rotation (the anchor most often right on training pairs) and the oracle (the
anchor nearest the truth: the ceiling of this probe).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch
from torch import nn

from model.data.co3d_format import list_categories, read_category
from model.training.feature_cache import StemCache, cache_pca

PCA_CHANNELS = 64


def angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    cos = ((a * b).sum(dim=(-1, -2)) - 1.0) / 2.0
    return torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0)))


def pair_index(cache: StemCache) -> tuple[torch.Tensor, torch.Tensor]:
    """Every ordered pair (i, j), i != j, of frames of one sequence: (P, 2) frame indices and (P, 3, 3) R_ij."""
    pairs = []
    for lo, hi in cache.sequence_ranges:
        f = torch.arange(lo, hi)
        i, j = torch.meshgrid(f, f, indexing="ij")
        keep = i != j
        pairs.append(torch.stack([i[keep], j[keep]], dim=1))
    pairs = torch.cat(pairs)
    r = cache.rotations.float()
    return pairs, r[pairs[:, 1]] @ r[pairs[:, 0]].transpose(-1, -2)


def farthest_anchors(rotations: torch.Tensor, count: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    pool = rotations[torch.randperm(len(rotations), generator=gen)[:20_000]]
    chosen = [pool[0]]
    nearest = angle_deg(pool, pool[0][None].expand_as(pool))
    for _ in range(count - 1):
        chosen.append(pool[int(nearest.argmax())])
        nearest = torch.minimum(nearest, angle_deg(pool, chosen[-1][None].expand_as(pool)))
    return torch.stack(chosen)


def nearest_anchor(rotations: torch.Tensor, anchors: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    d = torch.stack([angle_deg(rotations, a[None].expand_as(rotations)) for a in anchors], dim=1)
    return d.argmin(dim=1), d


def is_reduced(cache: StemCache) -> bool:
    """A cache of experiments/reduced_cache.py: maps already projected onto the PCA basis."""
    return cache.maps.shape[2] == PCA_CHANNELS


def features(cache: StemCache, kind: str, pca: torch.Tensor | None, variant: int) -> torch.Tensor:
    """(F, D) per-frame inputs of one crop variant (a reduced cache's pooled input: its 64 channels' mean)."""
    maps = cache.maps[variant]
    if kind == "pooled":
        return torch.cat([m.float().mean(dim=(2, 3)) for m in maps.split(1024)])
    if is_reduced(cache):
        return maps.float().flatten(1)
    mean, basis = pca
    out = []
    for m in maps.split(1024):
        x = m.float().permute(0, 2, 3, 1)  # (B, h, w, C)
        out.append(((x - mean) @ basis).flatten(1))
    return torch.cat(out)


class PairClassifier(nn.Module):
    def __init__(self, dim: int, anchors: int, hidden: int = 512) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(2 * dim, hidden),
            nn.GELU(),
            nn.Dropout(0.1),
            nn.Linear(hidden, hidden),
            nn.GELU(),
            nn.Linear(hidden, anchors),
        )

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([a, b], dim=-1))


def sequence_classes(data: Path, cache: StemCache) -> list[str]:
    """Per sequence of the cache: "well-posed", "symmetric" or "unlabelled" (from the annotations)."""
    kinds = {}
    for category in list_categories(data):
        for sequence in read_category(data / category)[1]:
            kinds[sequence["sequence_name"]] = (sequence.get("symmetry") or {}).get("kind", "unlabelled")
    classes = []
    for name in cache.sequence_names:
        kind = kinds.get(name, "unlabelled")
        classes.append("well-posed" if kind == "none" else "unlabelled" if kind == "unlabelled" else "symmetric")
    return classes


def run_arm(kind, train, test, anchors, labels, steps, seed) -> tuple[torch.Tensor, float]:
    torch.manual_seed(seed)
    pca = (
        cache_pca(train["cache"], PCA_CHANNELS, seed) if kind == "spatial" and not is_reduced(train["cache"]) else None
    )
    variants = [features(train["cache"], kind, pca, v) for v in range(train["cache"].num_variants)]
    mean = torch.cat(variants).mean(0)
    std = torch.cat(variants).std(0).clamp_min(1e-4)
    variants = [(v - mean) / std for v in variants]
    test_x = (features(test["cache"], kind, pca, 0) - mean) / std
    model = PairClassifier(variants[0].shape[1], len(anchors))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=0.05)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=1e-3, total_steps=steps, pct_start=0.05)
    pairs = train["pairs"]
    gen = torch.Generator().manual_seed(seed)
    start = time.perf_counter()
    model.train()
    for _ in range(steps):
        idx = torch.randint(len(pairs), (512,), generator=gen)
        va, vb = torch.randint(len(variants), (2,), generator=gen).tolist()
        logits = model(variants[va][pairs[idx, 0]], variants[vb][pairs[idx, 1]])
        loss = nn.functional.cross_entropy(logits, labels[idx], label_smoothing=0.05)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    seconds = time.perf_counter() - start
    model.eval()
    with torch.no_grad():
        tp = test["pairs"]
        predicted = torch.cat(
            [model(test_x[tp[s : s + 4096, 0]], test_x[tp[s : s + 4096, 1]]).argmax(1) for s in range(0, len(tp), 4096)]
        )
    return angle_deg(anchors[predicted], test["truth"]), seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--train-cache", type=Path, required=True)
    parser.add_argument("--test-cache", type=Path, required=True, help="built from the test split when missing")
    parser.add_argument("--anchors", type=int, default=96)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--arms", nargs="+", default=["pooled", "spatial"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)
    train_cache = StemCache.load(args.train_cache)
    if not args.test_cache.is_file():
        from model.aden import ADen
        from model.config import cpu
        from model.data.co3d import CO3DDataset
        from model.training.feature_cache import build_stem_cache

        model = ADen(cpu().model.replace(image_size=train_cache.image_size))
        dataset = CO3DDataset(args.data, None, "test", train_cache.image_size, (2, 2), jitter=False)
        build_stem_cache(dataset, model, train_cache.stem_blocks, 1, args.seed).save(args.test_cache)
    test_cache = StemCache.load(args.test_cache)
    train_pairs, train_truth = pair_index(train_cache)
    test_pairs, test_truth = pair_index(test_cache)
    anchors = farthest_anchors(train_truth, args.anchors, args.seed)
    labels, _ = nearest_anchor(train_truth, anchors)
    _, test_to_anchor = nearest_anchor(test_truth, anchors)
    constant = anchors[torch.bincount(labels, minlength=len(anchors)).argmax()]
    errors = {
        "identity": angle_deg(torch.eye(3).expand_as(test_truth), test_truth),
        "best constant": angle_deg(constant[None].expand_as(test_truth), test_truth),
        "oracle anchor": test_to_anchor.min(dim=1).values,
    }
    seconds = {}
    train = {"cache": train_cache, "pairs": train_pairs}
    test = {"cache": test_cache, "pairs": test_pairs, "truth": test_truth}
    for arm in args.arms:
        errors[f"probe, {arm}"], seconds[arm] = run_arm(arm, train, test, anchors, labels, args.steps, args.seed)
    seq_class = sequence_classes(args.data, test_cache)
    frame_class = torch.zeros(test_cache.rotations.shape[0], dtype=torch.long)
    names = ["well-posed", "symmetric", "unlabelled"]
    for (lo, hi), cls in zip(test_cache.sequence_ranges, seq_class, strict=True):
        frame_class[lo:hi] = names.index(cls)
    pair_class = frame_class[test_pairs[:, 0]]
    summary = {}
    for c, name in enumerate(names):
        mask = pair_class == c
        if mask.any():
            summary[name] = {"pairs": int(mask.sum())} | {
                method: {t: round(100 * float((e[mask] < t).float().mean()), 2) for t in (15, 30)}
                for method, e in errors.items()
            }
    command = (
        f"python experiments/observability_probe.py --data {args.data} --train-cache {args.train_cache} "
        f"--test-cache {args.test_cache} --anchors {args.anchors} --steps {args.steps} --out {args.out}"
    )
    meta = {
        "command": command,
        "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores, 1 torch thread",
        "train_pairs": len(train_pairs),
        "train_sequences": len(train_cache.sequence_names),
        "test_sequences": len(test_cache.sequence_names),
        "anchors": args.anchors,
        "train_seconds": {k: round(v, 1) for k, v in seconds.items()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "summary": summary}, indent=1))
    lines = [f"Observability probe (`{command}`, {meta['machine']}): Acc@15 / Acc@30 in % of ordered test pairs.", ""]
    for name, row in summary.items():
        lines += [f"**{name} objects** ({row['pairs']} pairs)", "", "| method | Acc@15 | Acc@30 |", "|---|---|---|"]
        lines += [f"| {m} | {row[m][15]:.1f} | {row[m][30]:.1f} |" for m in errors]
        lines.append("")
    args.out.with_suffix(".md").write_text("\n".join(lines))
    print("\n".join(lines))
    print(json.dumps(meta, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

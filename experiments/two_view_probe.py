"""Is the relative pose observable in a render? Classical two-view geometry as a probe (issue 17), and the
"matches alone" baseline of issue 18: SIFT matches and a MAGSAC++ essential matrix for every pair of frames of
every sequence, against two priors that ignore the pixels.

    python experiments/two_view_probe.py data/render-v2-sample --split test --out docs/learning/two_view_probe.json

Per pair (i < j, frames in capture order): the essential matrix's rotation when its pair is trusted (enough
inliers), else the identity; Acc@15 and Acc@30 by the true angle between the views, for well-posed objects and
symmetric ones apart. Priors: the identity for every pair, and the best constant rotation (the training
split's pair rotation, among 2,000 drawn, that is within 15 degrees of most training pairs), both on the same
pairs. Photos are the render's full frames with their annotated intrinsics.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
from PIL import Image

from model.data.co3d import build_index
from model.data.co3d_format import list_categories, opencv_camera
from model.two_view.epipolar import pair_geometry
from model.two_view.features import sift_features

GAP_BUCKETS = ((0, 30), (30, 60), (60, 90), (90, 180))
THRESHOLDS = (15, 30)


def angle_deg(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Geodesic angle(s) in degrees between rotations (..., 3, 3)."""
    cos = (np.einsum("...ij,...ij->...", r1, r2) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def sequence_cameras(root: Path, entry) -> list[tuple[np.ndarray, np.ndarray, Path]]:
    out = []
    for frame in entry.frames:
        path = root / frame.image_path
        with Image.open(path) as img:
            w, h = img.size
        r, _, k = opencv_camera(frame.viewpoint, (h, w))
        out.append((r.numpy(), k.numpy(), path))
    return out


def pair_rotations(cameras) -> list[tuple[int, int, np.ndarray]]:
    """(i, j, R_ij) for i < j: R_ij = R_j R_i^T maps camera-i coordinates to camera-j's."""
    return [(i, j, cameras[j][0] @ cameras[i][0].T) for i in range(len(cameras)) for j in range(i + 1, len(cameras))]


def best_constant_rotation(root: Path, categories: list[str], draws: int, seed: int) -> np.ndarray:
    truths = []
    for category in categories:
        for entry in build_index(root, category, "train"):
            truths += [r for _, _, r in pair_rotations(sequence_cameras(root, entry))]
    truths = np.stack(truths)
    rng = np.random.default_rng(seed)
    candidates = truths[rng.choice(len(truths), size=min(draws, len(truths)), replace=False)]
    sample = truths[rng.choice(len(truths), size=min(20_000, len(truths)), replace=False)]
    hits = [(angle_deg(c[None], sample) < 15).mean() for c in candidates]
    return candidates[int(np.argmax(hits))]


def probe(root: Path, split: str, constant: np.ndarray, max_sequences: int | None) -> tuple[list[dict], dict]:
    rows, timing = [], {"features_s": 0.0, "pairs_s": 0.0, "images": 0, "pairs": 0}
    for category in list_categories(root):
        entries = build_index(root, category, split)[:max_sequences]
        for entry in entries:
            kind = (entry.symmetry or {}).get("kind", "unlabelled")
            cls = "well-posed" if kind == "none" else "unlabelled" if kind == "unlabelled" else "symmetric"
            cameras = sequence_cameras(root, entry)
            start = time.perf_counter()
            feats = [sift_features(np.asarray(Image.open(p).convert("RGB")), k) for _, k, p in cameras]
            timing["features_s"] += time.perf_counter() - start
            timing["images"] += len(feats)
            for i, j, truth in pair_rotations(cameras):
                start = time.perf_counter()
                pair = pair_geometry(feats[i], feats[j])
                timing["pairs_s"] += time.perf_counter() - start
                timing["pairs"] += 1
                estimate = pair.rotation if pair.trusted else np.eye(3)
                rows.append(
                    {
                        "class": cls,
                        "gap": float(angle_deg(truth, np.eye(3))),
                        "matches": float(angle_deg(estimate, truth)),
                        "identity": float(angle_deg(np.eye(3), truth)),
                        "constant": float(angle_deg(constant, truth)),
                        "trusted": pair.trusted,
                        "inliers": pair.inliers,
                    }
                )
    return rows, timing


def summarise(rows: list[dict]) -> dict:
    out: dict = {}
    for cls in sorted({r["class"] for r in rows}):
        mine = [r for r in rows if r["class"] == cls]
        table = {}
        for low, high in ((0, 180), *GAP_BUCKETS):
            bucket = [r for r in mine if low <= r["gap"] < high or (high == 180 and r["gap"] == 180)]
            if not bucket:
                continue
            entry = {"pairs": len(bucket), "trusted_share": round(float(np.mean([r["trusted"] for r in bucket])), 3)}
            for method in ("matches", "identity", "constant"):
                for t in THRESHOLDS:
                    entry[f"{method}_acc@{t}"] = round(100 * float(np.mean([r[method] < t for r in bucket])), 2)
            table[f"{low}-{high}"] = entry
        out[cls] = table
    return out


def markdown(summary: dict, meta: dict) -> str:
    lines = [
        f"Two-view probe on `{meta['root']}` split {meta['split']} (`{meta['command']}`, {meta['machine']}). "
        "Acc@15 / Acc@30 in % of frame pairs, by the true angle between the two views.",
        "",
    ]
    for cls, table in summary.items():
        lines += [
            f"**{cls} objects**",
            "",
            "| angle between views | pairs | trusted pairs | matches Acc@15 | matches Acc@30 | identity Acc@15 "
            "| best constant Acc@15 |",
            "|---|---|---|---|---|---|---|",
        ]
        for gap, e in table.items():
            lines.append(
                f"| {gap} | {e['pairs']} | {100 * e['trusted_share']:.0f}% | {e['matches_acc@15']:.1f} | "
                f"{e['matches_acc@30']:.1f} | {e['identity_acc@15']:.1f} | {e['constant_acc@15']:.1f} |"
            )
        lines.append("")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="an `aden render` output (data v2)")
    parser.add_argument("--split", default="test", help="the split probed (the constant prior is fitted on train)")
    parser.add_argument("--max-sequences", type=int, default=None, help="first sequences per category only")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="results JSON (a .md table is written beside it)")
    args = parser.parse_args()
    categories = list_categories(args.root)
    constant = best_constant_rotation(args.root, categories, 2000, args.seed)
    rows, timing = probe(args.root, args.split, constant, args.max_sequences)
    command = "python experiments/two_view_probe.py " + " ".join(
        [str(args.root), "--split", args.split, "--out", str(args.out)]
        + (["--max-sequences", str(args.max_sequences)] if args.max_sequences else [])
    )
    meta = {
        "root": str(args.root),
        "split": args.split,
        "command": command,
        "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores",
        "constant_rotation_angle_deg": round(float(angle_deg(constant, np.eye(3))), 1),
        "ms_per_image_features": round(1000 * timing["features_s"] / max(1, timing["images"]), 2),
        "ms_per_pair_matching_and_essential": round(1000 * timing["pairs_s"] / max(1, timing["pairs"]), 2),
    }
    summary = summarise(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "summary": summary}, indent=1))
    args.out.with_suffix(".md").write_text(markdown(summary, meta))
    print(markdown(summary, meta))
    print(json.dumps(meta, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""docs/geometry.md: Acc@15 by the angle between the views for the model alone, the photos' matches alone and the
two together (issue 18), from three `aden evaluate --geometry off|only|on` runs on the same sequences.

    python scripts/geometry_report.py --off runs/v2/geometry-off.json --only runs/v2/geometry-only.json \
        --on runs/v2/geometry-on.json --out docs/geometry.md
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def table(results: dict[str, dict], group: str, cls: str) -> list[str]:
    buckets = results["off"]["by_gap"][group][cls]
    lines = [
        f"**{group} categories, {cls} objects**",
        "",
        "| angle between views | pairs | model alone | matches alone | model + matches |",
        "|---|---|---|---|---|",
    ]
    for bucket, row in buckets.items():
        cells = [f"{results[m]['by_gap'][group][cls][bucket]['rot_acc@15']:.1f}" for m in ("off", "only", "on")]
        lines.append(f"| {bucket} deg | {row['pairs']} | " + " | ".join(cells) + " |")
    return lines + [""]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for mode in ("off", "only", "on"):
        parser.add_argument(f"--{mode}", type=Path, required=True)
    parser.add_argument(
        "--val", type=Path, nargs="*", default=[], metavar="FILE", help="--geometry on runs on val, one a weight"
    )
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    results = {m: json.loads(getattr(args, m).read_text()) for m in ("off", "only", "on")}
    meta = results["on"]["meta"]
    lines = [
        "# Geometry-guided ranking: the model, the photos' matches, and both",
        "",
        "Written by `scripts/geometry_report.py` from three `aden evaluate` runs; do not edit by hand. Top-1 "
        "rotation Acc@15 (%) of ordered image pairs, pooled over N = 2..8, by the true angle between the two views. "
        "Matches alone: each image's essential-matrix rotation to image 1 (SIFT, mutual ratio test, MAGSAC++), the "
        "identity where too few inliers support one. Model + matches: ADen's hypotheses and the essential matrix's "
        "rotation, ranked by the discriminator's logit plus the weighted Sampson log-likelihood "
        f"(weight {meta.get('geometry_weight')}; a sweep of it on the validation split, where run, is at the end).",
        "",
        f"Model `{meta['checkpoint']}` on `{meta['data']}`, split {meta['split']}, first {meta['max_sequences']} "
        f"sequences of each category; {meta['hardware']}. Commands:",
        "",
        *[f"- `{results[m]['meta']['command']}` ({results[m]['meta']['seconds']} s)" for m in ("off", "only", "on")],
        "",
    ]
    for group in results["off"]["by_gap"]:
        for cls in ("well-posed", "symmetric"):
            if cls in results["off"]["by_gap"][group]:
                lines += table(results, group, cls)
    if args.val:
        lines += [
            "## The weight on the validation split",
            "",
            "| weight | top-1 Acc@15, seen categories (mean over N) | well-posed, 0-30 deg | command |",
            "|---|---|---|---|",
        ]
        for path in args.val:
            run = json.loads(path.read_text())
            mean = sum(row["rot_acc@15"] for row in run["seen"].values()) / len(run["seen"])
            close = run["by_gap"]["seen"]["well-posed"]["0-30"]["rot_acc@15"]
            weight, command = run["meta"]["geometry_weight"], run["meta"]["command"]
            lines.append(f"| {weight} | {mean:.1f} | {close:.1f} | `{command}` |")
        lines.append("")
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""How far the essential matrix of a pair can be trusted, by how well a homography explains the same matches and the
angle between the views: every pair of frames of the first sequences of each category in a split, SIFT + ratio
test + MAGSAC++ as `aden evaluate --geometry` computes them (model/two_view). For each ceiling on the homography's
inliers over the essential matrix's, the share of pairs trusted and the share of those whose rotation is within 15
degrees, overall and by backdrop. Chooses model/two_view/epipolar.py's MAX_HOMOGRAPHY_RATIO on val.

    python experiments/geometry_trust.py --data data/render-v2 --split val --max-sequences 3 \
        --out runs/geometry/trust-val.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path

import torch

from model.data.co3d import CO3DDataset, list_categories
from model.evaluation.evaluate import backdrop_style
from model.evaluation.geometry_eval import GAP_BUCKETS, SequenceMatches
from model.geometry import geodesic_distance
from model.portable_paths import portable
from model.two_view.epipolar import pair_geometry

CEILINGS = (0.7, 0.8, 0.9, 0.95, 1.0, math.inf)


def pair_records(root: Path, split: str, max_sequences: int) -> list[dict]:
    records = []
    for category in list_categories(root):
        try:
            dataset = CO3DDataset(root, [category], split, 224, 2, jitter=False, fixed_orders=False)
        except ValueError:
            continue
        for s in range(min(max_sequences, len(dataset.sequences))):
            frames = list(range(len(dataset.sequences[s].frames)))
            backdrop = backdrop_style(root, category, dataset.sequences[s].name)
            whole = dataset.get_set(s, frames)
            matches = SequenceMatches(root, whole)
            rotations = whole["rotations"].double()
            for a, b in itertools.combinations(range(len(frames)), 2):
                truth = rotations[b] @ rotations[a].T
                gap = float(torch.rad2deg(geodesic_distance(truth, torch.eye(3, dtype=torch.float64))))
                pair = pair_geometry(matches.features(a), matches.features(b), max_homography_ratio=math.inf)
                error = None
                if pair.trusted:
                    error = float(torch.rad2deg(geodesic_distance(torch.from_numpy(pair.rotation), truth)))
                records.append(
                    {
                        "category": category,
                        "backdrop": backdrop,
                        "gap": gap,
                        "inliers": pair.inliers,
                        "homography_ratio": pair.homography_ratio,
                        "error": error,
                    }
                )
    return records


def table(records: list[dict]) -> dict:
    out = {}
    for ceiling in CEILINGS:
        row = {}
        for low, high in GAP_BUCKETS:
            inside = [r for r in records if low <= r["gap"] < high or (high == 180 and r["gap"] >= 180)]
            trusted = [r for r in inside if r["error"] is not None and r["homography_ratio"] < ceiling]
            right = [r for r in trusted if r["error"] < 15]
            row[f"{low}-{high}"] = {
                "pairs": len(inside),
                "trusted_%": 100 * len(trusted) / max(1, len(inside)),
                "right_of_trusted_%": 100 * len(right) / max(1, len(trusted)),
                "right_of_all_%": 100 * len(right) / max(1, len(inside)),
            }
        out[str(ceiling)] = row
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--max-sequences", type=int, default=3)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    records = pair_records(args.data, args.split, args.max_sequences)
    backdrops = sorted({r["backdrop"] for r in records})
    result = {
        "command": portable("python " + " ".join(sys.argv)),
        "pairs": len(records),
        "by_ceiling": table(records),
        "by_backdrop": {b: table([r for r in records if r["backdrop"] == b]) for b in backdrops},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({**result, "records": records}, indent=1) + "\n")
    for floor, row in result["by_ceiling"].items():
        cells = "  ".join(
            f"{k}: {v['trusted_%']:.0f}% trusted, {v['right_of_trusted_%']:.0f}% right" for k, v in row.items()
        )
        print(f"ceiling {floor:>4}: {cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

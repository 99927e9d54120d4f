"""docs/benchmark.md's symmetry-aware section (issue 21): on the renders with symmetry labels (data v2), whether the
modes of each photo cover the rotations equivalent to the truth, and the symmetry-aware accuracy beside the plain one
and the prior's, for symmetric and well-posed objects, from one `aden evaluate` run.

    python -m model.reports.symmetry --eval runs/symmetry/test.json --benchmark docs/benchmark.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from model.evaluation.comparison import box_note
from model.evaluation.sections import SYMMETRY, splice_section

# Each table row: (key in the by-class rows of `aden evaluate`, what it is).
ROWS = (
    ("rot_acc@15", "top-1 Acc@15, plain (pairs)"),
    ("sym_rot_acc@15", "top-1 Acc@15, symmetry-aware (pairs)"),
    ("prior_sym_rot_acc@15", "the identity prior's Acc@15, symmetry-aware (pairs)"),
    ("modes_sym_acc@15", "some mode within 15 deg of a right answer (photos)"),
    ("mode_coverage", "equivalent rotations within 15 deg of a mode, mean share (photos)"),
    ("symmetric_flagged", "photos flagged symmetric (photos)"),
)


def pooled_over_n(table: dict) -> dict[str, float]:
    """The by-class rows of N = 2..8 pooled into one, each N weighted by its pairs (pair rows) or its photos."""
    out = {}
    for key, label in ROWS:
        per_photo = "(photos)" in label
        weights = {n: row["sets"] * ((int(n) - 1) if per_photo else int(n) * (int(n) - 1)) for n, row in table.items()}
        total = sum(weights.values())
        out[key] = sum(table[n][key] * w for n, w in weights.items()) / total if total else float("nan")
    out["sets"] = sum(row["sets"] for row in table.values())
    return out


def section(results: dict) -> str:
    meta = results.get("meta", {})
    lines = [
        "## Symmetry-aware evaluation (issue 21)",
        "",
        "Written by `model/reports/symmetry.py` from "
        f"`{meta.get('command', '?')}` ({meta.get('hardware', '?')}, {meta.get('date', '?')}). Symmetric objects "
        "carry the symmetry label data v2 renders with them (k-fold or continuous about the object's vertical "
        "axis, or spherical). A photo's modes (model/modes.py) cover an equivalent rotation when one of them lies "
        "within 15 degrees of it; for a continuous symmetry the equivalents are 12 turns 30 degrees apart, so 8 "
        "modes can cover at most 8/12 of them, and for a well-posed object the one equivalent is the truth. "
        "Pairs: the ordered pairs of each set; photos: every photo after the first, against the first. Pooled over "
        f"N = 2..8. {box_note([results])}",
        "",
    ]
    for group, classes in results.get("symmetry", {}).items():
        shown = {cls: pooled_over_n(table) for cls, table in sorted(classes.items()) if cls != "unlabelled"}
        if not shown:
            continue
        names = list(shown)
        lines += [f"### {group} categories", ""]
        lines.append("| figure | " + " | ".join(f"{c} objects ({shown[c]['sets']} sets)" for c in names) + " |")
        lines.append("|---" * (len(names) + 1) + "|")
        for key, label in ROWS:
            lines.append(f"| {label} | " + " | ".join(f"{shown[c][key]:.1f} %" for c in names) + " |")
        lines.append("")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--eval", type=Path, required=True, help="`aden evaluate --out` of a labelled split")
    parser.add_argument("--benchmark", type=Path, default=Path("docs/benchmark.md"))
    args = parser.parse_args()
    results = json.loads(args.eval.read_text())
    if not any(cls != "unlabelled" for classes in results.get("symmetry", {}).values() for cls in classes):
        raise SystemExit(f"{args.eval} has no symmetry-labelled objects: evaluate on data v2 (make data-v2)")
    page = args.benchmark.read_text() if args.benchmark.exists() else "# Benchmark\n"
    args.benchmark.write_text(splice_section(page, SYMMETRY, section(results)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

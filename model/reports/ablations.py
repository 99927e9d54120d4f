"""docs/benchmark.md's section on the shipped model's inference ablations (issue 46, item 6): the same checkpoint on
the same test sets, one inference choice changed a row: how the hypotheses are ranked (MM at the discriminator's
top 50, as served; MM at all M; KDE; the discriminator's argmax, the paper's) and how many are generated (M).
The paper's training ablations (no noisy negatives, no fusion across views) need a training run each and are not
here yet. `make benchmark-ablations` runs the evaluations and this writer:

    python -m model.reports.ablations --runs docs/learning/ablations --page docs/benchmark.md
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from model.evaluation.pooled import class_table, pooled_over_n
from model.evaluation.sections import ABLATIONS, PLACES, splice_section

# (run name, what it changes): the first row is the model as served.
ROWS = (
    ("shipped", "as served: MM at the discriminator's top 50 of M = 500"),
    ("mm-all", "MM at all 500"),
    ("kde", "KDE (equal weights, one bandwidth) at all 500"),
    ("discriminator", "the discriminator's argmax (the paper's ranking)"),
    ("m250", "M = 250 (the first 250 queries), MM at the top 50"),
    ("m100", "M = 100, MM at the top 50"),
    ("m50", "M = 50, MM at all 50"),
)
HEADING = "## Inference ablations of the shipped model"


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def row_cells(results: dict) -> list[str]:
    """Well-posed Acc@15 and symmetric objects' symmetry-aware Acc@15, seen and unseen categories, and the ranking's
    ms a set."""
    cells = []
    for symmetry_class, metric in (("well-posed", "rot_acc@15"), ("symmetric", "sym_rot_acc@15")):
        for group in ("seen", "unseen"):
            cells.append(_pct(pooled_over_n([class_table(results, group, symmetry_class)], metric)))
    rank_ms = results.get("rank_ms_per_set")
    return [*cells, "-" if rank_ms is None else f"{rank_ms:.1f}"]


def section(runs: dict[str, dict]) -> str:
    first = runs[ROWS[0][0]]["meta"]
    lines = [
        HEADING,
        "",
        "Written by `model/reports/ablations.py` (`make benchmark-ablations`) from `aden evaluate` runs of the shipped "
        f"checkpoint on data v2's {first['split']} split (held-out objects), the first {first['max_sequences']} "
        f"sequences a category, {first['orders']} orders, crops at the objects' mask boxes (`--boxes "
        f"{first.get('boxes') or 'mask'}`, the paper's protocol): one inference choice changed a row. Top-1 Acc@15 "
        "(%), the mean over N = 2..8 of each N pooled over a class's sets; symmetric objects count a rotation within "
        "15 degrees of any symmetric equivalent. The paper's training ablations (without noisy negatives, without "
        "the fusion across views) need a training run each: not run yet.",
        "",
        "| inference | well-posed, seen | well-posed, unseen | symmetric, seen | symmetric, unseen | rank ms / set |",
        "|---|---|---|---|---|---|",
        *(f"| {label} | " + " | ".join(row_cells(runs[name])) + " |" for name, label in ROWS if name in runs),
        "",
        "Commands:",
        "",
        *(f"- `{runs[name]['meta']['command']}`" for name, _ in ROWS if name in runs),
        "",
        f"Hardware: {first['hardware']}.",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, required=True, help="a folder of <row name>.json (ROWS)")
    parser.add_argument("--page", type=Path, default=Path("docs/benchmark.md"))
    args = parser.parse_args(argv)
    runs = {
        name: json.loads((args.runs / f"{name}.json").read_text())
        for name, _ in ROWS
        if (args.runs / f"{name}.json").is_file()
    }
    if ROWS[0][0] not in runs:
        raise SystemExit(f"error: no {ROWS[0][0]}.json in {args.runs}: the served model's row is the reference")
    args.page.write_text(splice_section(args.page.read_text(), ABLATIONS, section(runs), before=PLACES[ABLATIONS]))
    print(f"wrote the {ABLATIONS} section of {args.page} ({len(runs)} rows)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Issue 29's speed goal: the shipped model's served forward against the previous model's (docs/learning.md).

    python -m model.reports.model_swap --runs runs/model-swap --markdown docs/learning.md

Reads `make performance-model-swap`'s bench runs, `<model>-<round>.json` for the models `previous` and `shipped`
(`aden bench`'s service reference: 9 JPEGs decoded, then one model call with the ranking, in process). Rounds
alternate the two models, since this host's speed moves by tens of percent within minutes: each round's ratio
compares runs a minute apart, and the section quotes the median.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from model.evaluation.sections import splice_section

ROOT = Path(__file__).resolve().parents[2]

SECTION = "e2e-speed"
MODELS = ("previous", "shipped")
GOAL_RATIO = 1.3  # the issue: within 1.3x of the forward it was filed against; judged here against the previous model


def rounds(runs: Path) -> list[dict[str, dict]]:
    found = []
    for k in range(1, 100):
        paths = {m: runs / f"{m}-{k}.json" for m in MODELS}
        if not all(p.is_file() for p in paths.values()):
            break
        found.append({m: json.loads(p.read_text())["service_reference"] for m, p in paths.items()})
    if not found:
        raise SystemExit(f"no complete round of {', '.join(MODELS)} runs in {runs}")
    return found


def section(found: list[dict[str, dict]]) -> str:
    lines = [
        "### Issue 29's speed goal: the shipped model's served forward",
        "",
        "Written by `model/reports/model_swap.py` (`make performance-model-swap`): `aden bench`'s service reference"
        " (9 JPEGs of 640 x 480, one model call with the model's own ranking, in process, fp32), the previous shipped"
        " model and the shipped one alternated round by round on this host, the training run paused. Median ms of"
        " each run's samples.",
        "",
        "| round | previous (ms) | shipped (ms) | shipped / previous | shipped's ranking | runtime |",
        "|---|---|---|---|---|---|",
    ]
    ratios = []
    for k, pair in enumerate(found, 1):
        previous, shipped = (pair[m]["forward"]["median_ms"] for m in MODELS)
        ratios.append(shipped / previous)
        ranking = pair["shipped"].get("ranking", "discriminator")
        candidates = pair["shipped"].get("candidates")
        named = ranking if candidates is None else f"{ranking} at {candidates} candidates"
        lines.append(
            f"| {k} | {previous:.1f} | {shipped:.1f} | {ratios[-1]:.2f} | {named} | {pair['shipped']['runtime']} |"
        )
    ratio = statistics.median(ratios)
    met = "met" if ratio <= GOAL_RATIO else "not met"
    shipped_ms = statistics.median(pair["shipped"]["forward"]["median_ms"] for pair in found)
    lines += [
        "",
        f"Median ratio {ratio:.2f} against the previous model (the issue asks for 1.3x at most of the forward it was"
        f" filed against, 157 ms, which issue 32 has since cut for the previous model): {met}; the shipped model's"
        f" served forward {shipped_ms:.1f} ms (median of the rounds' medians).",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, required=True)
    parser.add_argument("--markdown", type=Path, default=ROOT / "docs" / "learning.md")
    args = parser.parse_args(argv)
    body = section(rounds(args.runs))
    args.markdown.write_text(splice_section(args.markdown.read_text(), SECTION, body))
    print(body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

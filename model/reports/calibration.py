"""docs/benchmark-v1.md's calibration section (issue 21), from `aden calibrate`'s record and `aden evaluate` on the
test split of the calibrated checkpoint; draws the reliability diagram and judges whether the temperature lowers the
test split's ECE. It writes no checkpoint: the shipped model's temperature is fitted by `make ship-e2e`.

    python -m model.reports.calibration --fit runs/calibration/fit.json --eval runs/calibration/test.json \
        --calibrated runs/calibration/calibrated.safetensors \
        --benchmark docs/benchmark-v1.md --plot docs/calibration/reliability.png --store docs/calibration
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

from model.calibration import ECE_BINS
from model.checkpoint import read_temperature
from model.evaluation.comparison import box_note
from model.evaluation.reliability_plot import reliability_diagram
from model.evaluation.report import calibration_table
from model.evaluation.sections import CALIBRATION, splice_section

GOAL_ECE = 0.05  # issue 21's bar on the test split


def improves(calibration: dict) -> bool:
    """The temperature is worth keeping only if it lowers the top-1's ECE and does not raise the top mode's, on the
    test split."""
    raw, calibrated = calibration["raw"], calibration["calibrated"]
    return calibrated["top1"]["ece"] < raw["top1"]["ece"] and calibrated["mode"]["ece"] <= raw["mode"]["ece"]


def cost_lines(cost: dict) -> list[str]:
    """The modes' cost per request (experiments/modes_cost.py): grouping and masses against the model's forward."""
    lines = [
        f"Cost of the modes per request (`{cost['command']}`, {cost['hardware']}, torch {cost['torch']}, "
        f"{cost['date']}; medians): the grouping of all M hypotheses and the masses of every photo after the first, "
        "against the model's forward of the same set.",
        "",
        "| photos | M | T | modes ms | forward ms | modes per photo |",
        "|---|---|---|---|---|---|",
    ]
    for row in cost["rows"]:
        counts = row["modes_per_image"]
        lines.append(
            f"| {row['views']} | {row['hypotheses']} | {row['temperature']:.4g} | {row['modes_ms']:.2f} | "
            f"{row['forward_ms']:.1f} | {min(counts)}-{max(counts)} |"
        )
    return lines


def resolution(entry: dict) -> str:
    """Where the calibrated confidences fall: a calibrated figure that gives every image the same value is honest
    but tells images apart no better than the base rate."""
    bins = [b for b in entry["top1"]["bins"] if b["count"]]
    shares = ", ".join(
        f"[{b['lower']:.3f}, {b['upper']:.3f}): {b['count']} images, accuracy {b['accuracy']:.3f}" for b in bins
    )
    verdict = (
        " Nearly every image gets the same confidence, close to the share of correct top-1s: calibrated, but it tells "
        'good answers from bad ones little (the discriminator does not rank its hypotheses, README, "The model").'
        if len(bins) <= 3
        else ""
    )
    return f"The calibrated top-1 confidences occupy {len(bins)} of {ECE_BINS} bins ({shares}).{verdict}"


def section(fit: dict, results: dict, kept: bool, plot: str, cost: dict | None) -> str:
    meta = results["meta"]
    calibration = results["calibration"]
    raw, calibrated = calibration["raw"], calibration["calibrated"]
    goal = [
        f"{name}: {calibrated[key]['ece']:.3f} against {raw[key]['ece']:.3f} raw, "
        + ("met" if calibrated[key]["ece"] <= GOAL_ECE else "not met")
        for key, name in (("top1", "top-1"), ("mode", "top mode"))
    ]
    decision = (
        "it lowers the test split's ECE, so the model keeps it in its checkpoint's metadata "
        f"(`temperature` = {fit['temperature']:.6g}; the weights are unchanged)"
        if kept
        else "it does not lower the test split's ECE (top-1 lower and top mode not higher), so the model "
        "keeps the raw softmax"
    )
    return "\n".join(
        [
            "## Calibration (issue 21)",
            "",
            "Written by `model/reports/calibration.py` (`make calibration`) from the runs below; `aden report` keeps "
            "this section when it rewrites the page.",
            "",
            f"- Temperature: T = {fit['temperature']:.4g}, fitted by `{fit['command']}` on {fit['hardware']}, "
            f"{fit['date']} ({fit['seconds']} s): {fit['objective']}; {fit['images_used']} of {fit['images']} "
            f"images of split `{fit['split']}` of `{fit['data']}` ({fit['max_sequences'] or 'all'} sequences a "
            f"category), NLL {fit['nll_raw']:.3f} raw, {fit['nll_calibrated']:.3f} calibrated.",
            "- The held-out sets: data/render-v1 has no validation split (its seen objects' sequences are split "
            "between train and test), so the temperature is fitted on the test split of an independent render "
            "of the same objects and categories with another seed (`data/render-v1-val`, seed 2): new sequences, "
            "none of them trained on, and none of the test sequences below. The test sets are render-v1's own test "
            "split (`data/render-v1-test`: `aden render --splits test` with render-v1's seed and sizes, each "
            "sequence the same bytes as in the full render).",
            f"- Test: `{meta['command']}` on {meta['hardware']}, torch {meta['torch']}, {meta['date']} "
            f"({meta['seconds']} s). Each non-reference image of every set is one sample (N = "
            f"{min(meta['n'])}..{max(meta['n'])}, {meta['orders']} orders a sequence, the first "
            f"{meta['max_sequences'] or 'all'} test sequences of each category).",
            # The fit's record keeps its --boxes at the top (records before the flag: the mask box); one sentence
            # holds for both runs, or box_note refuses.
            f"- {box_note([results, {'meta': fit}])}",
            f"- Confidence of the top-1: `mass_within_15deg` (the probability within 15° of it), correct when the "
            f"top-1 is within 15° of the truth; of the top mode: its probability, correct when its representative is. "
            f"ECE over {ECE_BINS} equal bins.",
            "",
            *calibration_table(calibration),
            "",
            f"Issue 21's goal, ECE at most {GOAL_ECE} on the test split: " + "; ".join(goal) + ".",
            f"Decision: {decision}.",
            "",
            resolution(calibrated),
            "",
            f"![reliability diagram: raw softmax and calibrated]({plot})",
            "",
            f"In the evaluation, the ranking with modes (softmax, top-k, the grouping, masses) took "
            f"{results['rank_ms_per_set']:.1f} ms a set against {results['head_ms_per_set']:.1f} ms for the "
            "generator and discriminator, on its batches of 16 sets (the answers' ranking at the calibrated T).",
            "",
            *(cost_lines(cost) if cost else []),
        ]
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fit", type=Path, required=True, help="the JSON `aden calibrate` wrote")
    parser.add_argument("--eval", type=Path, required=True, help="`aden evaluate` on the test split, calibrated")
    parser.add_argument("--calibrated", type=Path, required=True, help="the checkpoint `aden calibrate` wrote")
    parser.add_argument("--benchmark", type=Path, default=Path("docs/benchmark-v1.md"))
    parser.add_argument("--plot", type=Path, default=Path("docs/calibration/reliability.png"))
    parser.add_argument("--store", type=Path, default=Path("docs/calibration"), help="copies of the JSONs")
    parser.add_argument("--cost", type=Path, default=None, help="the JSON experiments/modes_cost.py wrote")
    args = parser.parse_args()
    fit, results = json.loads(args.fit.read_text()), json.loads(args.eval.read_text())
    calibration = results.get("calibration", {})
    if "calibrated" not in calibration:
        raise SystemExit(f"{args.eval} has no calibrated record: evaluate the checkpoint `aden calibrate` wrote")
    if abs(read_temperature(args.calibrated) - fit["temperature"]) > 1e-9:
        raise SystemExit(f"{args.calibrated} does not hold the temperature of {args.fit}")
    kept = improves(calibration)
    title = f"{Path(results['meta']['checkpoint']).name}, test split of {Path(results['meta']['data']).name}"
    reliability_diagram(calibration, args.plot, title)
    args.store.mkdir(parents=True, exist_ok=True)
    cost = json.loads(args.cost.read_text()) if args.cost else None
    for source, name in ((args.fit, "fit.json"), (args.eval, "test.json"), (args.cost, "cost.json")):
        if source is not None and source.resolve() != (args.store / name).resolve():
            shutil.copyfile(source, args.store / name)
    plot = os.path.relpath(args.plot, args.benchmark.parent)
    page = args.benchmark.read_text() if args.benchmark.is_file() else "# Benchmark\n"
    args.benchmark.write_text(splice_section(page, CALIBRATION, section(fit, results, kept, plot, cost)))
    print(f"wrote the calibration section of {args.benchmark} and {args.plot}; kept: {kept}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

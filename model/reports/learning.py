"""Writes docs/learning.md: the staged proof of issue 16, from measured runs only.

    python -m model.reports.learning --bisect runs/bisect/duck24.json \
        --stage "1. Overfit (duck, 19 train sequences)" runs/overfit/checkpoint.safetensors \
            runs/overfit/eval-train.json runs/overfit/eval-test.json \
        --out docs/learning.md

Each stage row: the training split's and the test split's prior (the identity rotation), best-of-M (the
generator's best hypothesis) and top-1 (the discriminator's pick) rotation Acc@15, averaged over N and over
categories, with the commands that made the model and the figures.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from datetime import datetime, timezone
from pathlib import Path

from model.checkpoint import read_metadata
from model.hardware import describe_hardware
from model.portable_paths import portable, resolved

THRESHOLD = 15


def _mean_over_n(table: dict, key: str) -> float:
    return sum(row[key] for row in table.values()) / len(table)


def split_figures(results: dict, group: str | None = None, symmetry_class: str | None = None) -> dict:
    """N-averaged Acc@15: category-averaged over a group's categories (seen, else unseen), or, with a symmetry class
    ("well-posed", "symmetric"), pooled over that class's sets in the group."""
    group = group or ("seen" if "seen" in results else "unseen")
    table = results["symmetry"][group][symmetry_class] if symmetry_class else results[group]
    first = next(iter(table.values()))
    return {
        "prior": _mean_over_n(table, f"prior_rot_acc@{THRESHOLD}"),
        "best_of_m": _mean_over_n(table, f"best_of_m_acc@{THRESHOLD}"),
        "top1": _mean_over_n(table, f"rot_acc@{THRESHOLD}"),
        "top1_sym": _mean_over_n(table, f"sym_rot_acc@{THRESHOLD}") if f"sym_rot_acc@{THRESHOLD}" in first else None,
        "prior_sym": _mean_over_n(table, f"prior_sym_rot_acc@{THRESHOLD}")
        if f"prior_sym_rot_acc@{THRESHOLD}" in first
        else None,
        "top1_n": {int(n): row[f"rot_acc@{THRESHOLD}"] for n, row in table.items()},
        "sets": sum(row["sets"] for row in table.values()),
    }


def stage_section(title: str, checkpoint: Path, evaluations: list[Path]) -> list[str]:
    lines = [
        f"## {title}",
        "",
        "| split | sets | prior Acc@15 | best-of-M Acc@15 | top-1 Acc@15 | symmetry-aware prior | symmetry-aware top-1 "
        "| top-1 Acc@15 by N |",
        "|---|---|---|---|---|---|---|---|",
    ]
    commands = []
    for path in evaluations:
        results = json.loads(path.read_text())
        split = results["meta"].get("split", "test")
        rows = [(f"{group} categories", group, None) for group in ("seen", "unseen") if group in results]
        for group in ("seen", "unseen"):
            classes = results.get("symmetry", {}).get(group, {})
            rows += [(f"{group}, {cls} objects", group, cls) for cls in ("well-posed", "symmetric") if cls in classes]
        for label, group, cls in rows:
            figures = split_figures(results, group, cls)
            by_n = ", ".join(f"{n}: {v:.1f}" for n, v in sorted(figures["top1_n"].items()))
            symmetric = "-" if figures["top1_sym"] is None else f"{figures['top1_sym']:.1f}"
            prior_sym = "-" if figures["prior_sym"] is None else f"{figures['prior_sym']:.1f}"
            lines.append(
                f"| {split}: {label} | {figures['sets']} | {figures['prior']:.1f} | {figures['best_of_m']:.1f} | "
                f"**{figures['top1']:.1f}** | {prior_sym} | {symmetric} | {by_n} |"
            )
        commands.append(f"`{results['meta']['command']}` ({results['meta']['seconds']} s)")
    lines += ["", *_model_lines(checkpoint), ""]
    lines += [
        "Figures: " + "; ".join(commands) + ".",
        "",
    ]
    return lines


def recipe_command(checkpoint: Path) -> str:
    """The `aden train` command that made the checkpoint ("?" where it records none)."""
    return portable(json.loads(read_metadata(checkpoint).get("recipe", "{}")).get("command", "?"))


def init_checkpoint(command: str) -> Path | None:
    """The checkpoint a training command was fine-tuned from (`--init`), or None."""
    return resolved(command.split(" --init ", 1)[1].split(" ", 1)[0]) if " --init " in command else None


def _model_lines(checkpoint: Path) -> list[str]:
    """How the checkpoint was made, and, when it was fine-tuned from another (`--init`), how that one was."""
    meta = read_metadata(checkpoint)
    command = recipe_command(checkpoint)
    lines = [f"Model: `{command}`: {meta.get('train_steps', '?')} steps in {meta.get('train_seconds', '?')} s."]
    initial = init_checkpoint(command)
    if initial is not None and initial.is_file():
        lines = ["Warm start: " + _model_lines(initial)[0].removeprefix("Model: "), ""] + lines
    return lines


def bisect_section(path: Path) -> list[str]:
    data = json.loads(path.read_text())
    base = data["results"][0]["arm"]
    lines = [
        "## The bisection: which setting of the full recipe stops learning",
        "",
        "The project's fusion transformer and generator (M = 1, the pose-regression objective) on frozen cached "
        f"MobileNetV2 features of `{data['data']}`, scored on training pairs (evaluation crops, 256 fixed pairs). "
        "The base arm is the probe that learns; each other arm changes one setting.",
        "",
        "| arm | change from the base | "
        + " | ".join(f"step {h['step']}" for h in data["results"][0]["history"])
        + " |",
        "|---|---|" + "---|" * len(data["results"][0]["history"]),
    ]
    for result in data["results"]:
        arm = result["arm"]
        changes = ", ".join(f"{k} = {v}" for k, v in arm.items() if k != "name" and v != base[k]) or "none"
        cells = " | ".join(f"{h['acc15']:.1f} % ({h['median_deg']:.0f} deg)" for h in result["history"])
        lines.append(f"| {arm['name']} | {changes} | {cells} |")
    lines += ["", f"Each cell: train-pair Acc@15 (median error). Command: `{data.get('command', '?')}`.", ""]
    return lines


def _flag_value(command: str, flag: str) -> str:
    """The JSON after `flag` in a recorded command line (its quotes were lost when it was recorded)."""
    if f"{flag} " not in command:
        return "{}"
    rest = command.split(f"{flag} ", 1)[1]
    depth = 0
    for i, char in enumerate(rest):
        depth += {"{": 1, "}": -1}.get(char, 0)
        if depth == 0:
            return rest[: i + 1]
    return rest


def training_curves(runs: list[str]) -> list[str]:
    """Training-batch top-1 Acc@15 and best-of-M error (running means of 8 logged points) of each run, from its
    TensorBoard log: the arms of the recipe search, including those that did not help."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    rows, steps = [], (250, 500, 1000, 1500, 2000)
    for spec in runs:
        label, path = spec.rsplit("=", 1)
        events = EventAccumulator(str(Path(path) / "tensorboard"))
        events.Reload()
        accuracy = events.Scalars("train/top1_acc15")
        best = {e.step: e.value for e in events.Scalars("train/best_of_m_error_deg")}

        def around(step: int, accuracy=accuracy, best=best) -> str:
            window = [e for e in accuracy if step - 200 < e.step <= step]
            if not window or window[-1].step < step - 25:
                return "-"
            acc = 100 * sum(e.value for e in window) / len(window)
            return f"{acc:.0f} % ({best[window[-1].step]:.1f} deg)"

        recipe = json.loads(read_metadata(Path(path) / "checkpoint.safetensors").get("recipe", "{}"))
        command = recipe.get("command", "")
        overrides = " ".join(f"`{flag} {_flag_value(command, flag)}`" for flag in ("--model", "--loss"))
        rows.append(f"| {label} | " + " | ".join(around(s) for s in steps) + f" | {overrides} |")
    return [
        "## The recipe search on the stage-1 data",
        "",
        "Each run is `aden train --data data/duck24 --preset cpu --stem-blocks 19 --variants 3 --batch-size 16 "
        "--n-range 2 8 --lr 3e-4 --warmup-steps 100 --lr-schedule cosine --bf16 on` with the overrides shown (the "
        "warm-start rows: the commands in the stage section) on the duck's 19 training sequences. Cells: top-1 "
        "Acc@15 of the training batches (jittered crops, N = 2..8, running mean over the last 200 steps) and "
        "best-of-M error at that step. Runs cut short show '-'.",
        "",
        "| run | " + " | ".join(f"step {s}" for s in steps) + " | recipe (model and loss overrides) |",
        "|---|" + "---|" * len(steps) + "---|",
        *rows,
        "",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bisect", type=Path, nargs="*", default=[])
    parser.add_argument(
        "--stage", nargs="+", action="append", default=[], metavar="TITLE CHECKPOINT EVAL_JSON",
        help="a stage: its title, the checkpoint, then one or more `aden evaluate` JSON files",
    )  # fmt: skip
    parser.add_argument("--runs", nargs="*", default=[], metavar="LABEL=RUN_DIR", help="training runs to tabulate")
    parser.add_argument("--notes", type=Path, default=None, help="markdown appended as it is (what did not help)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    lines = [
        "# Learning: the staged proof that the model estimates pose",
        "",
        "Written by `model/reports/learning.py` from measured runs; do not edit by hand. Acc@15: the share of "
        "ordered image pairs whose relative rotation is within 15 degrees (the paper's metric), averaged over "
        "N = 2..8 and categories. Prior: the identity rotation for every pair. Best-of-M: each image's best of "
        "the generator's M hypotheses. Top-1: the discriminator's pick, what the service returns first.",
        "",
    ]
    for stage in args.stage:
        if len(stage) < 3:
            raise SystemExit("--stage needs TITLE CHECKPOINT EVAL_JSON [EVAL_JSON ...]")
        lines += stage_section(stage[0], Path(stage[1]), [Path(p) for p in stage[2:]])
    if args.runs:
        lines += training_curves(args.runs)
    for path in args.bisect:
        lines += bisect_section(path)
    if args.notes:
        lines += [args.notes.read_text().rstrip(), ""]
    command = "python -m model.reports.learning " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    lines.append(f"Written by `{command}`")
    lines += ["", f"at {datetime.now(timezone.utc).isoformat(timespec='seconds')} on {describe_hardware()}."]
    args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()

"""`make overfit`'s verdict, and its section of docs/learning.md.

    python -m model.reports.overfit --run runs/overfit --min-train-top1 90 --markdown docs/learning.md

The pipeline check passes when the recipe memorises the duck's training sequences: top-1 Acc@15 on the training
split (N-averaged over its categories, as the stage table reads) at least --min-train-top1, and above the identity
prior. The held-out sequences are tabled, not judged: one object's 19 sequences do not generalise. With --markdown,
the page's "## Stage 1" section is replaced by this run's table and commands and the rest of the page is kept, so
the stage-2 runs need not be at hand. Exits 1 when the check fails (after writing the section: a failure is a result).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from datetime import datetime, timezone
from pathlib import Path

from model.hardware import describe_hardware

# The stage table is the learning report's, so both pages read alike.
from model.reports.learning import init_checkpoint, recipe_command, split_figures, stage_section

TITLE = "Stage 1: overfit one object (the duck, 19 training sequences)"
STAGE_HEADING = "## Stage 1"


def verdict(train_results: dict, minimum: float) -> tuple[bool, str]:
    """Whether the training split's top-1 clears `minimum` and the prior, and a line that says so."""
    figures = split_figures(train_results)
    passed = figures["top1"] >= minimum and figures["top1"] > figures["prior"]
    line = (
        f"train top-1 Acc@15 {figures['top1']:.1f} % (prior {figures['prior']:.1f} %, best-of-M "
        f"{figures['best_of_m']:.1f} %) against the bar of {minimum:.0f} %: {'passed' if passed else 'FAILED'}"
    )
    return passed, line


def training_precision(run: Path) -> str:
    """What `--bf16 auto` resolved to for the run in `run` (its train_config.json), and for its `--init` run."""

    def precision(directory: Path) -> str:
        config = directory / "train_config.json"
        if not config.is_file():
            return "unknown"
        return "bf16 autocast" if json.loads(config.read_text()).get("bf16") else "fp32"

    parts = [f"ADen {precision(run)}"]
    initial = init_checkpoint(recipe_command(run / "checkpoint.safetensors"))
    if initial is not None:
        parts.insert(0, f"warm start {precision(initial.parent)}")
    return ", ".join(parts)


def replace_stage_section(page: str, section: str) -> str:
    """`page` with its "## Stage 1" section (up to the next "## " heading) replaced, else `section` put first."""
    lines = page.splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith(STAGE_HEADING)]
    if not starts:
        first = next((i for i, line in enumerate(lines) if line.startswith("## ")), len(lines))
        starts, end = [first], first
    else:
        end = next((i for i in range(starts[0] + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    return "\n".join(lines[: starts[0]] + section.rstrip("\n").splitlines() + [""] + lines[end:]) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=Path, required=True, help="the ADen run: checkpoint and eval-{train,test}.json")
    parser.add_argument("--min-train-top1", type=float, default=90.0)
    parser.add_argument("--markdown", type=Path, default=None, help="the page whose Stage 1 section is replaced")
    args = parser.parse_args()
    train_eval, test_eval = args.run / "eval-train.json", args.run / "eval-test.json"
    passed, line = verdict(json.loads(train_eval.read_text()), args.min_train_top1)
    print(line)
    if args.markdown is not None:
        command = "python -m model.reports.overfit " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        section = stage_section(TITLE, args.run / "checkpoint.safetensors", [train_eval, test_eval])
        section += [
            f"Trained in: {training_precision(args.run)} (`--bf16 auto`: bf16 only where the CPU has it natively).",
            "",
            f"Verdict: {line}.",
            "",
            f"Section written by `{command}` at {datetime.now(timezone.utc).isoformat(timespec='seconds')} on "
            f"{describe_hardware()}.",
            "",
        ]
        args.markdown.write_text(replace_stage_section(args.markdown.read_text(), "\n".join(section)))
    if not passed:
        raise SystemExit(1)


if __name__ == "__main__":
    main()

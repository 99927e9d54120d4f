"""The sloppy-box fine-tune's curves (scripts/finetune_sloppy.sh, issue 43 item 3): each run's kept checkpoints
scored on the val sample of held-out objects, photos only, and the run and step chosen there (the best well-posed
Acc@15; never a test split; step 0 is the shipped model itself). Writes the figures as JSON, which
`aden box-finder report --finetune` renders in docs/boxes.md.

    python scripts/finetune_sloppy_report.py --run runs/finetune-sloppy --run runs/finetune-sloppy-lr1e-5 \
        --json docs/boxes/finetune_sloppy.json
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.box_finder.report import point_figures  # noqa: E402
from model.checkpoint import read_metadata  # noqa: E402
from model.portable_paths import portable  # noqa: E402


def chunk_seconds(run: Path, step: int) -> float:
    """The training seconds of the chunk that ended at `step` (each chunk's checkpoint counts its own)."""
    if step == 0:
        return 0.0
    return float(read_metadata(run / f"step-{step}.safetensors")["train_seconds"])


def curve(run: Path) -> list[dict]:
    """Every val-<step>.json of the run, by step, as the report's figures, with the chunk's training seconds."""
    points = []
    for path in run.glob("val-*.json"):
        match = re.fullmatch(r"val-(\d+)\.json", path.name)
        if match:
            step = int(match.group(1))
            figures = point_figures(json.loads(path.read_text()))
            points.append({"step": step, "chunk_seconds": chunk_seconds(run, step), **figures})
    if not points:
        raise SystemExit(f"error: no val-<step>.json in {run}: run scripts/finetune_sloppy.sh first")
    return sorted(points, key=lambda point: point["step"])


def learning_rate(run: Path) -> str | None:
    """The --lr of the run's recipe (any kept checkpoint's), or None before its first chunk."""
    for path in sorted(run.glob("step-*.safetensors")):
        words = json.loads(read_metadata(path)["recipe"])["command"].split()
        return words[words.index("--lr") + 1] if "--lr" in words else None
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, action="append", required=True, help="a run folder (repeatable)")
    parser.add_argument("--json", type=Path, required=True)
    args = parser.parse_args(argv)
    runs = [{"run": portable(str(run)), "lr": learning_rate(run), "points": curve(run)} for run in args.run]
    candidates = [(run, point) for run in runs for point in run["points"]]
    best_run, best = max(candidates, key=lambda pair: pair[1]["well_posed"])
    figures = {"runs": runs, "chosen": {"run": best_run["run"], "step": best["step"]}}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(figures, indent=2) + "\n")
    for run in runs:
        for point in run["points"]:
            print(f"{run['run']} (lr {run['lr']}) step {point['step']:5d}: well-posed {point['well_posed']:.1f} %")
    print(f"chosen: {best_run['run']} step {best['step']}; wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

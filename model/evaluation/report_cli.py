"""`aden report`: writes docs/benchmark.md from an `aden evaluate` JSON, its checkpoint and its data's card."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from model.checkpoint import read_metadata
from model.evaluation.comparison import sample_efficiency_plot
from model.evaluation.report import benchmark_markdown
from model.evaluation.sections import carry_sections
from model.portable_paths import resolved


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", type=Path, nargs="+", help="JSON files written by `aden evaluate` (one model)")
    parser.add_argument("--out", type=Path, default=Path("docs/benchmark.md"))
    parser.add_argument("--plot", type=Path, default=None, help="sample-efficiency PNG (default: beside --out)")


def run(args: argparse.Namespace) -> int:
    runs = [json.loads(path.read_text()) for path in args.results]
    meta = runs[0].get("meta", {})
    recorded = resolved(meta.get("checkpoint", ""))
    checkpoint_meta = read_metadata(recorded) if recorded.is_file() else {}
    card_path = Path(meta.get("data", "")) / "dataset_card.md"
    card = card_path.read_text() if card_path.is_file() else None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    plot_path = args.plot or args.out.parent / "sample_efficiency.png"
    plotted = sample_efficiency_plot(runs, plot_path)
    relative = os.path.relpath(plot_path, args.out.parent) if plotted else None
    page = benchmark_markdown(runs, checkpoint_meta, card, relative)
    if args.out.is_file():  # the sections other scripts write (the calibration's) stay
        page = carry_sections(args.out.read_text(), page)
    args.out.write_text(page)
    print(f"wrote {args.out}")
    return 0

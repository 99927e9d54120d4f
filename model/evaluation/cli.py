"""`aden evaluate`: the paper's metrics for a checkpoint on a CO3D v2 root, as JSON and a markdown table."""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import torch

from model.checkpoint import SHIPPED_CHECKPOINT
from model.data.co3d_format import list_categories
from model.evaluation.evaluate import evaluate
from model.evaluation.report import markdown_table
from model.hardware import describe_hardware
from model.inference import PosePredictor


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, required=True, help="CO3D v2 root")
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--categories", nargs="*", default=None, help="default: every category in --data")
    parser.add_argument("--n", type=int, nargs="+", default=list(range(2, 9)), help="set sizes (paper: 2..8)")
    parser.add_argument("--orders", type=int, default=5, help="fixed orders per sequence (protocol: 5)")
    parser.add_argument("--ranking", choices=("discriminator", "kde", "mm"), default="discriminator")
    parser.add_argument("--out", type=Path, required=True, help="results JSON (a .md table is written beside it)")


def run(args: argparse.Namespace) -> int:
    if not args.checkpoint.is_file():
        raise SystemExit(f"error: checkpoint {args.checkpoint} not found")
    predictor = PosePredictor.from_checkpoint(args.checkpoint)
    predictor.ranking = args.ranking
    categories = args.categories or list_categories(args.data)
    started = time.time()
    results = evaluate(predictor, args.data, categories, args.n, args.orders)
    results["meta"] = {
        "command": "aden " + " ".join(sys.argv[1:]),
        "checkpoint": str(args.checkpoint),
        "model": predictor.config.name,
        "ranking": args.ranking,
        "data": str(args.data),
        "hardware": describe_hardware(),
        "torch": torch.__version__,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "seconds": round(time.time() - started, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    args.out.with_suffix(".md").write_text(markdown_table(results))
    print(markdown_table(results))
    return 0

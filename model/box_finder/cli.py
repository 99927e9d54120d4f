"""`aden box-finder train | quantize | sets | benchmark-section | report`: the finder trained on a render's masks
(its threshold chosen on the val split), its int8 graph, a set-consensus study, docs/benchmark.md's photos section,
and docs/boxes.md from those and `aden evaluate --boxes` runs (the cost: `aden box-finder-bench`, in perf/)."""

from __future__ import annotations

import argparse
import json
import logging
from datetime import datetime, timezone
from pathlib import Path

import torch

from model.box_finder.data import cached_split
from model.box_finder.training import box_ious, choose_threshold, save, train, validation_logits
from model.checkpoint import SHIPPED_FINDER
from model.hardware import describe_hardware


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    _configure_train(sub.add_parser("train", help="train on a render's masks; threshold chosen on its val split"))
    quantize = sub.add_parser("quantize", help="the int8 graph beside the weights, calibrated on the training split")
    quantize.add_argument("--data", type=Path, required=True, help="the render the weights were trained on")
    quantize.add_argument("--weights", type=Path, default=SHIPPED_FINDER)
    quantize.add_argument("--cache", type=Path, default=None, help="aden box-finder train's --cache")
    quantize.add_argument("--frames-per-sequence", type=int, default=2, help="as the weights were trained")
    quantize.add_argument("--json", type=Path, default=None, help="val IoU and time a photo, fp32 and int8")
    sets = sub.add_parser("sets", help="per-photo boxes against a set-consensus rule, IoU on whole sequences")
    sets.add_argument("--data", type=Path, required=True)
    sets.add_argument("--split", default="val")
    sets.add_argument("--per-category", type=int, default=4, help="sequences a category")
    sets.add_argument("--finder", type=Path, default=SHIPPED_FINDER)
    sets.add_argument("--json", type=Path, required=True)
    section = sub.add_parser("benchmark-section", help="docs/benchmark.md's photos-only section, spliced in")
    section.add_argument(
        "--pair", action="append", required=True, metavar="SPLIT=PHOTOS_JSON,MASK_JSON", help="one per test split"
    )
    section.add_argument("--page", type=Path, default=Path("docs/benchmark.md"))
    report = sub.add_parser("report", help="write docs/boxes.md from the training JSON, bench JSON and evaluations")
    report.add_argument("--training", type=Path, required=True, help="aden box-finder train --json")
    report.add_argument("--bench", type=Path, required=True, help="aden box-finder-bench --out")
    report.add_argument(
        "--evaluation", action="append", default=[], metavar="LABEL=JSON", help="aden evaluate --out, one per row"
    )
    report.add_argument("--out", type=Path, default=Path("docs/boxes.md"))
    report.add_argument("--readme", type=Path, default=None, help="also rewrite this README's boxes block")
    report.add_argument("--int8", type=Path, default=None, help="aden box-finder quantize --json")
    report.add_argument("--sets", type=Path, default=None, help="aden box-finder sets --json")
    report.add_argument(
        "--finetune", type=Path, default=None, help="scripts/finetune_sloppy_report.py --json (sloppy-box fine-tune)"
    )


def _configure_train(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, required=True, help="a CO3D v2 root with masks (aden render)")
    parser.add_argument("--out", type=Path, default=SHIPPED_FINDER)
    parser.add_argument("--cache", type=Path, default=None, help="folder for the prepared splits (safetensors)")
    parser.add_argument("--frames-per-sequence", type=int, default=2)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--json", type=Path, default=None, help="the curve and validation figures, as JSON")


def _quantize(args: argparse.Namespace) -> int:
    from model.box_finder.quantize_cli import run_quantize

    return run_quantize(args)


def _sets(args: argparse.Namespace) -> int:
    from model.box_finder.runtime import BoxFinder
    from model.box_finder.set_study import set_study

    figures = {
        "command": args.command_line,
        **set_study(args.data, args.split, args.per_category, BoxFinder(args.finder)),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(figures, indent=2) + "\n")
    print(json.dumps(figures, indent=2))
    return 0


def _benchmark_section(args: argparse.Namespace) -> int:
    from model.box_finder.report import benchmark_section
    from model.evaluation.sections import FIRST_HEADING, PHOTOS, splice_section

    pairs = {}
    for item in args.pair:
        split, files = item.split("=", 1)
        photos, mask = (json.loads(Path(f).read_text()) for f in files.split(","))
        pairs[split] = (photos, mask)
    page = splice_section(args.page.read_text(), PHOTOS, benchmark_section(pairs), before=FIRST_HEADING)
    args.page.write_text(page)
    print(f"wrote the {PHOTOS} section of {args.page}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from model.box_finder.report import write_report

    evaluations = dict(item.split("=", 1) for item in args.evaluation)
    named = (("int8", args.int8), ("sets", args.sets), ("finetune", args.finetune))
    extras = {name: path for name, path in named if path is not None}
    runs = {k: Path(v) for k, v in evaluations.items()}
    write_report(args.training, args.bench, runs, args.out, args.readme, extras)
    print(f"wrote {args.out}")
    return 0


def run(args: argparse.Namespace) -> int:
    return ACTIONS[args.action](args)


def _train(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    if args.threads:
        torch.set_num_threads(args.threads)
    cache = args.cache
    train_data = cached_split(
        args.data, "train", args.frames_per_sequence, cache and cache / "finder_train.safetensors"
    )
    val_data = cached_split(args.data, "val", 1, cache and cache / "finder_val.safetensors")
    logging.info("train %d photos, val %d", len(train_data), len(val_data))
    net, curve = train(train_data, val_data, args.steps, args.batch_size, args.lr, args.seed)
    logits = validation_logits(net, val_data)
    threshold, by_threshold = choose_threshold(logits, val_data)
    ious = box_ious(logits, val_data, threshold)
    figures = {
        "threshold": threshold,
        "val_iou_by_threshold": by_threshold,
        "val_iou_mean": float(ious.mean()),
        "val_iou_median": float(sorted(ious)[len(ious) // 2]),
        "val_share_iou_0.5": float((ious >= 0.5).mean()),
        "val_share_iou_0.75": float((ious >= 0.75).mean()),
        "val_photos": len(val_data),
        "train_photos": len(train_data),
    }
    recipe = {
        "command": args.command_line,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "hardware": describe_hardware(),
    }
    save(net, args.out, {"threshold": str(threshold), "validation": figures, "recipe": recipe})
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"recipe": recipe, "validation": figures, "curve": curve}, indent=2) + "\n")
    print(json.dumps(figures, indent=2))
    return 0


# Each subcommand's handler: one table, so that no action falls through to another's (tests/box_finder/test_cli.py).
ACTIONS = {
    "train": _train,
    "quantize": _quantize,
    "sets": _sets,
    "benchmark-section": _benchmark_section,
    "report": _report,
}

"""`aden info`: a preset's or a checkpoint's configuration and parameter counts, as JSON."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from model.aden import ADen
from model.checkpoint import load_checkpoint, read_metadata
from model.config import PRESETS, get_preset


def configure(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    source.add_argument("--checkpoint", type=Path)


def parameter_counts(model: ADen) -> dict[str, int]:
    parts = ("backbone", "fusion", "generator", "discriminator")
    counts = {part: sum(p.numel() for p in getattr(model, part).parameters()) for part in parts}
    counts["total"] = sum(p.numel() for p in model.parameters())
    return counts


def run(args: argparse.Namespace) -> int:
    if args.checkpoint:
        model = load_checkpoint(args.checkpoint)
        extra = {k: v for k, v in read_metadata(args.checkpoint).items() if k not in ("config", "format")}
    else:
        model = ADen(get_preset(args.preset).model.replace(pretrained_backbone=False))
        extra = {}
    report = {"config": model.config.to_dict(), "parameters": parameter_counts(model), "metadata": extra}
    print(json.dumps(report, indent=2))
    return 0

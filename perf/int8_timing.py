"""ONNX Runtime fp32 against the int8 backbone (model/onnx_int8.py), one predictor forward each, alternated in one
run (model/runtime_choice.py faster_runtime): medians per set size, as JSON (docs/performance/int8.json).

    .venv/bin/python -m perf.int8_timing --onnx-cache CACHE --out docs/performance/int8.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from datetime import datetime, timezone
from pathlib import Path

import torch

from model.checkpoint import SHIPPED_CHECKPOINT
from model.hardware import describe_hardware
from model.inference import PosePredictor
from model.onnx_int8 import file_sha256, read_record
from model.portable_paths import portable
from model.runtime_choice import faster_runtime


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--onnx-cache", type=Path, required=True)
    parser.add_argument("--rounds", type=int, default=21)
    parser.add_argument("--sizes", type=int, nargs="+", default=[9, 3])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    predictors = {
        precision: PosePredictor.from_checkpoint(
            args.checkpoint, runtime="onnxruntime", precision=precision, onnx_cache=args.onnx_cache
        )
        for precision in ("fp32", "int8")
    }
    size = predictors["fp32"].config.image_size
    calls = {}
    for views in args.sizes:
        images = torch.randn(1, views, 3, size, size, generator=torch.Generator().manual_seed(views))
        params = torch.tensor([0.0, 0.0, 2.0]).expand(1, views, 3)
        mask = torch.ones(1, views, dtype=torch.bool)
        for precision, predictor in predictors.items():
            calls[(precision, views)] = lambda p=predictor, i=images, c=params, m=mask: p.forward(i, c, m)
    with torch.inference_mode():
        _, medians = faster_runtime(calls, rounds=args.rounds)
    record = read_record(args.onnx_cache, file_sha256(args.checkpoint))
    result = {
        "command": portable(".venv/bin/python -m perf.int8_timing " + " ".join(argv or sys.argv[1:])),
        "what": "PosePredictor.forward of one set, ONNX Runtime: fp32 (the whole forward) vs int8 backbone + fp32 "
        "fusion and heads; calls alternated, one warm-up each, medians in ms",
        "hardware": describe_hardware(),
        "threads": torch.get_num_threads(),
        "load_average_1_5_15": [round(x, 2) for x in os.getloadavg()],  # other work shares the machine
        "rounds": args.rounds,
        "median_ms": {str(views): {p: round(medians[(p, views)], 2) for p in predictors} for views in args.sizes},
        "accuracy_record": record,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result["median_ms"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""`aden quantize`: the int8 backbone of a checkpoint (model/onnx_int8.py), and its accuracy record.

Two steps, as the accuracy needs `aden evaluate` between them (`make int8` runs all of it):
  aden quantize --data data/render-v2                      # the graph, calibrated on the train split's crops
  aden quantize --accept FP32.json INT8.json               # the record: int8 within 0.5 points of fp32's Acc@15
Both write into the graph cache (--onnx-cache; default `.onnx-cache` beside the checkpoint, as the server's).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from model.checkpoint import SHIPPED_CHECKPOINT
from model.portable_paths import portable


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--data", type=Path, default=None, help="CO3D v2 root whose train split calibrates")
    parser.add_argument("--crops", type=int, default=None, help="calibration crops (default 128)")
    parser.add_argument(
        "--onnx-cache", type=Path, default=None, help="the graph cache (default: .onnx-cache beside the checkpoint)"
    )
    parser.add_argument(
        "--accept",
        nargs="+",
        type=Path,
        metavar="JSON",
        default=None,
        help="write the accuracy record instead of quantizing, from pairs of `aden evaluate` results (FP32 INT8 "
        "[FP32 INT8 ...]: --runtime onnxruntime, --precision fp32 and int8), the first pair on val",
    )


def run(args: argparse.Namespace) -> int:
    from model.onnx_int8 import (
        CALIBRATION_CROPS,
        accuracy_verdict,
        build_int8_graph,
        file_sha256,
        graph_path,
        write_record,
    )
    from model.onnx_runtime import default_cache_dir

    if not args.checkpoint.is_file():
        raise SystemExit(f"error: checkpoint {args.checkpoint} not found")
    cache = args.onnx_cache or default_cache_dir(args.checkpoint)
    sha = file_sha256(args.checkpoint)
    if args.accept is None:
        if args.data is None:
            raise SystemExit("error: quantizing needs --data (a CO3D v2 root with a train split)")
        from model.checkpoint import load_checkpoint

        path = build_int8_graph(
            load_checkpoint(args.checkpoint), args.checkpoint, cache, args.data, args.crops or CALIBRATION_CROPS
        )
        print(f"int8 backbone: {path}")
        return 0
    if not graph_path(cache, sha).is_file():
        raise SystemExit(f"error: no int8 graph of {args.checkpoint} in {cache}: run `aden quantize --data ...` first")
    if len(args.accept) % 2:
        raise SystemExit("error: --accept takes pairs: FP32_JSON INT8_JSON [FP32_JSON INT8_JSON ...]")
    loaded = [json.loads(p.read_text()) for p in args.accept]
    pairs = list(zip(loaded[::2], loaded[1::2], strict=True))
    for index, (fp32, int8) in enumerate(pairs):
        for result, want in ((fp32, "fp32"), (int8, "int8")):
            meta = result.get("meta", {})
            if meta.get("precision") != want or meta.get("runtime") != "onnxruntime":
                raise SystemExit(
                    f"error: expected an onnxruntime {want} evaluation, "
                    f"got {meta.get('runtime')} {meta.get('precision')}"
                )
            if meta.get("checkpoint_sha256") != sha:
                raise SystemExit(f"error: an evaluation of other weights than {args.checkpoint}")
        if fp32["meta"].get("split") != int8["meta"].get("split"):
            raise SystemExit("error: a pair's two evaluations are of different splits")
        if index == 0 and fp32["meta"].get("split") != "val":
            raise SystemExit(f"error: the gate is measured on val first, got {fp32['meta'].get('split')}")
    verdict = accuracy_verdict(pairs)
    path = write_record(cache, sha, verdict, [portable(str(p)) for p in args.accept])
    for group, figures in verdict["groups"].items():
        print(f"{group}: Acc@15 fp32 {figures['fp32']:.2f}, int8 {figures['int8']:.2f} (drop {figures['drop']:+.2f})")
    print(f"int8 {'passes' if verdict['passed'] else 'FAILS'} the {verdict['bound_points']}-point gate: {path}")
    return 0

"""`aden box-finder quantize`: the int8 graph written beside the weights, judged on val against fp32 and timed."""

from __future__ import annotations

import argparse
import json
import statistics
import time
from datetime import datetime, timezone

import numpy as np
import onnxruntime as ort

from model.box_finder.augment import plain
from model.box_finder.data import cached_split
from model.box_finder.network import INPUT_SIZE
from model.box_finder.quantize import calibration_photos, export_onnx, int8_path, quantize
from model.box_finder.runtime import load_network, one_thread_session
from model.box_finder.training import box_ious
from model.file_digest import file_sha256
from model.hardware import describe_hardware

TIMED_RUNS = 300


def _logits(session: ort.InferenceSession, photos: np.ndarray) -> np.ndarray:
    return np.concatenate([session.run(None, {"photos": photos[i : i + 64]})[0] for i in range(0, len(photos), 64)])


def _ms_per_photo(sessions: dict[str, ort.InferenceSession], photo: np.ndarray) -> dict[str, float]:
    """One photo a call, the sessions alternating call by call: medians in ms."""
    times: dict[str, list[float]] = {name: [] for name in sessions}
    for _ in range(TIMED_RUNS):
        for name, session in sessions.items():
            started = time.perf_counter()
            session.run(None, {"photos": photo})
            times[name].append(time.perf_counter() - started)
    return {name: 1000 * statistics.median(values) for name, values in times.items()}


def run_quantize(args: argparse.Namespace) -> int:
    net, metadata = load_network(args.weights)
    threshold = float(metadata["threshold"])
    cache = args.cache
    train = cached_split(args.data, "train", args.frames_per_sequence, cache and cache / "finder_train.safetensors")
    val = cached_split(args.data, "val", 1, cache and cache / "finder_val.safetensors")
    val_photos = plain(val.photos, INPUT_SIZE).numpy()
    calibration = calibration_photos(train)
    quantized = quantize(net, calibration, {"source_sha256": file_sha256(args.weights)})
    sessions = {"fp32": one_thread_session(export_onnx(net)), "int8": one_thread_session(quantized)}
    ious = {name: box_ious(_logits(s, val_photos)[:, 0], val, threshold) for name, s in sessions.items()}
    figures = {
        "command": args.command_line,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "hardware": describe_hardware(),
        "calibration_photos": len(calibration),
        "val_photos": len(val),
        "val_iou_mean": {name: float(v.mean()) for name, v in ious.items()},
        "val_share_iou_0.5": {name: float((v >= 0.5).mean()) for name, v in ious.items()},
        "ms_per_photo_median": _ms_per_photo(sessions, val_photos[:1]),
    }
    out = int8_path(args.weights)
    out.write_bytes(quantized)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    print(json.dumps(figures, indent=2))
    print(f"wrote {out}")
    return 0

"""ONNX Runtime options tried against the served session (issue 32's candidates), on the served checkpoint.

One set of N real photos (the service's crops) through the served graph for N, in sessions that differ from the
served one in one thing each: spin-waiting within runs only (`session.force_spinning_stop`), spin-waiting always,
and int8 dynamic quantisation of the graph's MatMul and Gemm nodes (onnxruntime.quantization: the fusion and the
heads' linear layers; the convolutions stay fp32). All are timed round-robin in one run, so a change in this
host's speed hits them alike, and each is compared with the served session's outputs on the same input: the
largest change of a hypothesis' rotation and of a logit, and on how many images 2..N the top-1 stays the same.
An option is adoptable only if it is faster and leaves the answers as they are.
"""

from __future__ import annotations

import io
import tempfile
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from model.aden import ADen
from model.fast_path import fold_batchnorm
from model.inference import PosePredictor
from model.onnx_runtime import OUTPUTS, SPIN_CONFIG, export_onnx, served_session_options
from perf.photos import jpeg_views
from perf.stats import summarise_ms, time_alternating

SERVED = "served: no spin-waiting"
SPIN_IN_RUNS = SPIN_CONFIG["within-runs"]  # the service's opt-in (ADEN_ONNX_SPIN=within-runs)
SPIN_ALWAYS = {"session.intra_op.allow_spinning": "1"}


def photo_set(predictor: PosePredictor, views: int) -> dict[str, np.ndarray]:
    """The feed of one set of `views` real 640x480 photos, cropped and normalised as the service does."""
    prepared = [predictor.prepare(Image.open(io.BytesIO(data)).convert("RGB")) for data in jpeg_views(views)]
    return {
        "images": torch.stack([c for c, _ in prepared])[None].numpy(),
        "crop_params": torch.stack([p for _, p in prepared])[None].float().numpy(),
        "mask": np.ones((1, views), dtype=bool),
    }


def fidelity(served: list[np.ndarray], other: list[np.ndarray]) -> dict[str, float | int]:
    """How far `other`'s outputs are from the served session's on the same feed."""
    out = dict(zip(OUTPUTS, served, strict=True))
    alt = dict(zip(OUTPUTS, other, strict=True))
    # The geodesic angle between each hypothesis' two rotations from their chord, 2 asin(|R1 - R2|_F / sqrt 8):
    # exactly 0 for equal ones, where acos of the trace reads a twentieth of a degree of float32 rounding.
    chord = np.linalg.norm((out["pred_rotations"] - alt["pred_rotations"]).astype(np.float64), axis=(-2, -1))
    angles = 2 * np.arcsin(np.clip(chord / np.sqrt(8), 0.0, 1.0))
    logits, alt_logits = out["pred_logits"][0, 1:], alt["pred_logits"][0, 1:]  # image 1 is the reference
    return {
        "max_rotation_change_deg": float(np.degrees(angles).max()),
        "max_logit_change": float(np.abs(logits - alt_logits).max()),
        "top1_same": int((logits.argmax(-1) == alt_logits.argmax(-1)).sum()),
        "images": int(logits.shape[0]),
    }


def served_graph(model: ADen, folder: Path, views: int) -> tuple[Path, dict[str, np.ndarray]]:
    """The served graph for sets of `views`, exported as the server exports it (BatchNorms folded), into `folder`,
    and the feed of one set of real photos for it."""
    feed = photo_set(PosePredictor(model), views)
    fold_batchnorm(model.backbone)
    return export_onnx(model.eval(), folder / "served.onnx", views), feed


def ort_options(model: ADen, views: int, threads: int, repeats: int, max_seconds: float) -> list[dict]:
    """One row per session: median / p90 ms, the served session's median over it, and the fidelity figures."""
    import onnxruntime
    from onnxruntime.quantization import QuantType, quantize_dynamic

    with tempfile.TemporaryDirectory() as scratch:
        graph, feed = served_graph(model, Path(scratch), views)
        int8 = Path(scratch) / "int8.onnx"
        quantize_dynamic(graph, int8, op_types_to_quantize=["MatMul", "Gemm"], weight_type=QuantType.QInt8)
        variants = {
            SERVED: (graph, None),
            "spin-waiting within runs only": (graph, SPIN_IN_RUNS),
            "spin-waiting always": (graph, SPIN_ALWAYS),
            "int8 dynamic MatMul / Gemm (fusion, heads)": (int8, None),
        }
        sessions = {
            name: onnxruntime.InferenceSession(
                str(path), served_session_options(threads, config), providers=["CPUExecutionProvider"]
            )
            for name, (path, config) in variants.items()
        }
    calls = {name: (lambda s=session: s.run(list(OUTPUTS), feed)) for name, session in sessions.items()}
    outputs = {name: call() for name, call in calls.items()}
    samples = time_alternating(calls, repeats=repeats, max_seconds=max_seconds)
    served_ms = summarise_ms(samples[SERVED])["median_ms"]
    rows = []
    for name in sessions:
        row = {"name": name, "n": views, "threads": threads, **summarise_ms(samples[name])}
        row["speedup"] = served_ms / row["median_ms"]
        row.update(fidelity(outputs[SERVED], outputs[name]))
        rows.append(row)
    return rows

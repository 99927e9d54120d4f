"""Runtimes tried against the adopted fast path, on the served checkpoint: torch.compile and ONNX Runtime.

torch.compile is opt-in in the service (ADEN_COMPILE); ONNX Runtime is measured only (docs/performance.md says
why). Both are compared with the adopted eager path in the same run, interleaved per N.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from torch import nn

from model.aden import ADen
from model.inference import PosePredictor
from perf.stats import summarise_ms, time_calls
from perf.suites import random_set


def compiled_forward(
    checkpoint_model: Callable[[], ADen], n_values: Sequence[int], repeats: int, max_seconds: float
) -> dict:
    """The adopted path eager and torch.compile'd (dynamic shapes), one set of N images, N = n_values.

    Compiling happens in the warm-up the service also runs (one set, then two sets, of 2 images): its seconds
    are reported, and the timed N then reuse those graphs.
    """
    eager = PosePredictor(checkpoint_model(), precision="auto", channels_last=True, fold_norms=True)
    compiled = PosePredictor(checkpoint_model(), precision="auto", channels_last=True, fold_norms=True, compile=True)
    started = time.perf_counter()
    with torch.inference_mode():
        for sets in (1, 2):
            compiled.forward(*random_set(compiled.config, 2, sets))
    compile_s = time.perf_counter() - started
    graphs_after_warmup = _graphs_compiled()
    rows = []
    with torch.inference_mode():
        for views in n_values:
            images, params = random_set(compiled.config, views)
            row = {"n": views, "precision": compiled.precision}
            for name, predictor in (("eager", eager), ("compiled", compiled)):
                call = lambda p=predictor, x=images, c=params: p.forward(x, c)  # noqa: E731
                row[name] = summarise_ms(time_calls(call, repeats=repeats, max_seconds=max_seconds))
            row["speedup"] = row["eager"]["median_ms"] / row["compiled"]["median_ms"]
            rows.append(row)
    return {
        "warmup_compile_s": compile_s,
        "graphs_after_warmup": graphs_after_warmup,
        "graphs_at_end": _graphs_compiled(),
        "rows": rows,
    }


def _graphs_compiled() -> int:
    """Graphs torch.compile has made in this process so far (a recompile for a new shape adds one)."""
    return int(torch._dynamo.utils.counters["stats"]["unique_graphs"])


class _WholeForward(nn.Module):
    """(B, N, 3, S, S) crops and (B, N, 3) crop parameters -> quaternions, translations, logits; every image real."""

    def __init__(self, model: ADen) -> None:
        super().__init__()
        self.model = model

    def forward(self, images: torch.Tensor, crop_params: torch.Tensor):
        batch, views = images.shape[:2]
        features = self.model.backbone(images.flatten(0, 1)).view(batch, views, -1)
        mask = torch.ones(batch, views, dtype=torch.bool, device=images.device)
        out = self.model.heads(self.model.fuse(features, crop_params, mask))
        return out["pred_quaternions"], out["pred_translations"], out["pred_logits"]


def onnx_runtime_forward(model: ADen, views: int, threads: int, folder: Path) -> Callable[[], object]:
    """The whole fp32 forward (BatchNorms folded) exported to ONNX with dynamic (B, N) and run by ONNX Runtime's
    CPU provider; returns the call to time. Raises ImportError without `pip install -e .[bench]`."""
    import onnxruntime

    predictor = PosePredictor(model, precision="fp32", fold_norms=True)  # folds the norms; the export traces this
    wrapper = _WholeForward(predictor.model).eval()
    images, params = random_set(predictor.config, views)
    path = folder / "aden.onnx"
    # The TorchScript exporter: torch 2.13's torch.export-based one failed to decompose this graph. Its warnings
    # (it is deprecated; tracing turns shape checks into constants) are expected: the test compares the outputs.
    # Grad off for the factored / folded heads; the transformer's fused fast path off, as ONNX has no such op.
    fastpath = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                wrapper,
                (images, params),
                str(path),
                dynamo=False,
                input_names=["images", "crop_params"],
                output_names=["quaternions", "translations", "logits"],
                dynamic_axes={name: {0: "sets", 1: "views"} for name in ("images", "crop_params")},
            )
    finally:
        torch.backends.mha.set_fastpath_enabled(fastpath)
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    feed = {"images": images.numpy(), "crop_params": params.numpy()}
    return lambda: session.run(None, feed)

"""Runtimes tried against the adopted fast path, on the served checkpoint: torch.compile and ONNX Runtime.

Both are opt-in in the service (ADEN_COMPILE, ADEN_RUNTIME=onnxruntime) and compared with the adopted eager path
in the same run.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import torch

from model.aden import ADen
from model.inference import PosePredictor
from perf.inputs import random_set
from perf.stats import summarise_ms, time_calls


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


def onnx_runtime_forward(model: ADen, views: int) -> Callable[[], object]:
    """The served onnxruntime runtime (model/onnx_runtime.py: the whole fp32 forward, BatchNorms folded, one graph
    per set size as the server exports them, torch's thread count) on one set of `views` images; returns the call
    to time. Raises RuntimeError without onnxruntime."""
    predictor = PosePredictor(model, runtime="onnxruntime")
    images, params = random_set(predictor.config, views)
    return lambda: predictor.forward(images, params)

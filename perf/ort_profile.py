"""The served ONNX graph stage by stage (issue 32), from ONNX Runtime's own profiler.

The service runs the exported graph, not torch's modules, so perf/profile.py's torch stages are not what it serves.
ORT's profiler times every kernel of a run; the exporter names each node after the module it came from
(`/backbone/features.3/...`), so a kernel's stage is the first part of its name. Nodes that ORT's optimiser made
(a fused `BiasGelu_token_19`) lose that path: they are counted in the stage of the kernel run just before them,
which with one inter-op thread is the node they were fused from. Each kernel is also classed as a convolution,
a matmul (MatMul, Gemm) or other (element-wise, norms, reshapes), which is what says whether a stage is bound by
arithmetic or by memory. Times are medians over runs of the served session's options with profiling on.
"""

from __future__ import annotations

import json
import statistics
import tempfile
from collections import defaultdict
from pathlib import Path

from model.aden import ADen
from model.onnx_runtime import served_session_options
from perf.ort_options import served_graph

STAGES = ("backbone", "fusion", "generator", "discriminator")
# Modules the exporter names apart from the stage that holds them in torch (ADen.fuse encodes the crops).
PART_OF = {"crop_encoding": "fusion"}
KERNEL_SUFFIX = "_kernel_time"


def op_class(op: str) -> str:
    """conv, matmul or other: what bounds a kernel (ORT's NCHWc convolutions are `Conv` or `FusedConv`)."""
    if "Conv" in op:
        return "conv"
    if op in ("MatMul", "Gemm", "FusedMatMul", "FusedGemm"):
        return "matmul"
    return "other"


def kernel_stages(events: list[dict]) -> list[list[tuple[str, str, float]]]:
    """Per model run, its kernels as (stage, op class, ms), from the profile's events in run order."""
    runs = sorted((e for e in events if e.get("cat") == "Session" and e["name"] == "model_run"), key=lambda e: e["ts"])
    nodes = sorted(
        (e for e in events if e.get("cat") == "Node" and e["name"].endswith(KERNEL_SUFFIX)), key=lambda e: e["ts"]
    )
    out: list[list[tuple[str, str, float]]] = [[] for _ in runs]
    stage, index = "other", 0
    for node in nodes:
        while index < len(runs) and node["ts"] > runs[index]["ts"] + runs[index]["dur"]:
            index += 1
        if index == len(runs):
            break
        name = node["name"]
        if name.startswith("/"):
            head = PART_OF.get(name.split("/")[1], name.split("/")[1])
            stage = head if head in STAGES else "other"
        out[index].append((stage, op_class(node["args"].get("op_name", "")), node["dur"] / 1000))
    return out


def summarise(events: list[dict], warmup: int) -> dict:
    """Median ms per stage and per (stage, op class) over the runs after `warmup`, and the runs' wall time."""
    runs = kernel_stages(events)[warmup:]
    per_stage: dict[str, list[float]] = defaultdict(list)
    per_class: dict[tuple[str, str], list[float]] = defaultdict(list)
    totals = []
    for kernels in runs:
        stage_ms: dict[str, float] = defaultdict(float)
        class_ms: dict[tuple[str, str], float] = defaultdict(float)
        for stage, kind, ms in kernels:
            stage_ms[stage] += ms
            class_ms[(stage, kind)] += ms
        for stage in {s for s, _, _ in kernels}:
            per_stage[stage].append(stage_ms[stage])
            for kind in ("conv", "matmul", "other"):
                per_class[(stage, kind)].append(class_ms[(stage, kind)])
        totals.append(sum(ms for _, _, ms in kernels))
    run_walls = [e["dur"] / 1000 for e in events if e.get("cat") == "Session" and e["name"] == "model_run"][warmup:]
    return {
        "stage_ms": {s: statistics.median(v) for s, v in per_stage.items()},
        "class_ms": {f"{s}/{k}": statistics.median(v) for (s, k), v in per_class.items()},
        "kernels_ms": statistics.median(totals),
        "run_ms": statistics.median(run_walls),
    }


def profile_graph(
    model: ADen, views: int, threads: int, stage_gflop: dict[str, float], roofline_gflops: float, runs: int = 20
) -> dict:
    """The served graph for `views` real photos, profiled: one row per stage (median kernel ms, its conv / matmul /
    other split, GFLOP from the torch profile's count, GFLOP/s, share of the roofline, floor ms) and the run."""
    import onnxruntime

    warmup = 3
    with tempfile.TemporaryDirectory() as scratch:
        graph, feed = served_graph(model, Path(scratch), views)
        options = served_session_options(threads)
        options.enable_profiling = True
        options.profile_file_prefix = str(Path(scratch) / "profile")
        session = onnxruntime.InferenceSession(str(graph), options, providers=["CPUExecutionProvider"])
        for _ in range(warmup + runs):
            session.run(None, feed)
        events = json.loads(Path(session.end_profiling()).read_text())
    summary = summarise(events, warmup)
    rows = []
    for stage in (*STAGES, "other"):
        if stage not in summary["stage_ms"]:
            continue
        ms = summary["stage_ms"][stage]
        gflop = stage_gflop.get(stage)
        row = {"stage": stage, "median_ms": ms, "gflop": gflop, "n": views, "threads": threads, "runs": runs}
        row.update({kind: summary["class_ms"].get(f"{stage}/{kind}", 0.0) for kind in ("conv", "matmul", "other")})
        if gflop:
            row["gflops_per_s"] = gflop / (ms / 1000)
            row["of_fp32_roofline"] = row["gflops_per_s"] / roofline_gflops
            row["floor_ms"] = 1000 * gflop / roofline_gflops
        rows.append(row)
    return {"rows": rows, "kernels_ms": summary["kernels_ms"], "run_ms": summary["run_ms"], "runs": runs}

"""perf/ort_profile.py: the served ONNX graph's kernels, by ORT's profiler, summed per stage and per kind of op."""

from __future__ import annotations

import pytest

from perf.ort_profile import kernel_stages, profile_graph
from perf.profile_report import ort_section
from perf.report import fmt, table
from tests.test_onnx_runtime import small_mobilenet

pytest.importorskip("onnxruntime", reason="the ONNX runtime comes with `pip install -e .[serve]`")


def _node(name: str, op: str, ts: int, dur: int) -> dict:
    return {"cat": "Node", "name": f"{name}_kernel_time", "ts": ts, "dur": dur, "args": {"op_name": op}}


def test_fused_nodes_count_with_the_stage_run_before_them_and_runs_stay_apart():
    events = [
        {"cat": "Session", "name": "model_run", "ts": 0, "dur": 100},
        _node("/backbone/features.0/Conv", "FusedConv", 1, 30),
        _node("/generator/pose_mlp.0/MatMul", "MatMul", 40, 20),
        _node("BiasGelu_token_19", "BiasGelu", 61, 10),  # fused by ORT: no module path
        {"cat": "Session", "name": "model_run", "ts": 200, "dur": 100},
        _node("/discriminator/MatMul_3", "MatMul", 210, 40),
        _node("/crop_encoding/Sin", "Sin", 251, 5),
    ]
    first, second = kernel_stages(events)
    assert first == [("backbone", "conv", 0.03), ("generator", "matmul", 0.02), ("generator", "other", 0.01)]
    assert second == [("discriminator", "matmul", 0.04), ("fusion", "other", 0.005)]


def test_the_served_graph_is_profiled_stage_by_stage():
    flops = {"backbone": 0.01, "fusion": 0.001, "generator": 0.002, "discriminator": 0.003}
    profile = profile_graph(small_mobilenet(), views=3, threads=1, stage_gflop=flops, roofline_gflops=50.0, runs=3)
    rows = {r["stage"]: r for r in profile["rows"]}
    assert {"backbone", "fusion", "generator", "discriminator"} <= set(rows)
    assert rows["backbone"]["conv"] > 0
    assert rows["backbone"]["matmul"] == 0
    assert rows["discriminator"]["matmul"] > 0
    assert rows["discriminator"]["conv"] == 0
    for row in rows.values():
        assert row["median_ms"] == pytest.approx(row["conv"] + row["matmul"] + row["other"], rel=0.5)
    assert rows["backbone"]["floor_ms"] == pytest.approx(1000 * 0.01 / 50.0)
    assert 0 < profile["kernels_ms"] <= profile["run_ms"]

    bench = {
        "meta": {"command": "aden bench --onnx", "date": "today", "hardware": "a test"},
        "roofline": {"fp32": {"gflops_best": 50.0}},
        "ort_profile": profile,
    }
    text = "\n".join(ort_section(bench, table, fmt))
    assert "## The served ONNX graph stage by stage" in text
    assert "| backbone |" in text
    assert "of what this host's matmul speed allows" in text
    assert ort_section({**bench, "ort_profile": None}, table, fmt) == []

"""perf/ort_options.py: each ONNX Runtime option is timed against the served session and compared with its answers."""

from __future__ import annotations

import pytest

from perf import ort_options_report
from perf.ort_options import SERVED, ort_options
from perf.report import fmt, table
from tests.test_onnx_runtime import small_mobilenet

pytest.importorskip("onnxruntime.quantization", reason="the options come with `pip install -e .[bench]`")


def test_each_option_is_timed_and_compared_with_the_served_session():
    rows = ort_options(small_mobilenet(), views=3, threads=1, repeats=2, max_seconds=1.0)
    by_name = {r["name"]: r for r in rows}
    assert [r["name"] for r in rows][:1] == [SERVED]
    assert len(rows) == 4
    served = by_name[SERVED]
    assert served["speedup"] == 1.0
    assert (served["max_rotation_change_deg"], served["max_logit_change"], served["top1_same"]) == (0.0, 0.0, 2)
    # Spinning changes scheduling, never arithmetic: the same outputs to the bit.
    for name in ("spin-waiting within runs only", "spin-waiting always"):
        assert by_name[name]["max_logit_change"] == 0.0
        assert by_name[name]["max_rotation_change_deg"] == 0.0
    int8 = by_name["int8 dynamic MatMul / Gemm (fusion, heads)"]
    assert int8["max_logit_change"] > 0.0  # the quantised graph really is another computation
    assert all(r["median_ms"] > 0 and r["images"] == 2 for r in rows)

    bench = {"meta": {"command": "aden bench --onnx", "date": "today", "hardware": "a test"}, "ort_options": rows}
    text = "\n".join(ort_options_report.section(bench, table, fmt))
    assert "## ONNX Runtime options against the served session" in text
    assert "| served: no spin-waiting |" in text
    assert "2 of 2" in text

"""perf/stream_report.py: the capture session's goal verdict comes from the measured median."""

from __future__ import annotations

from perf import report, stream_report


def _document(p50: float) -> dict:
    stage = {"p50": p50, "p90": 2 * p50}
    summary = {key: stage for key, _ in stream_report.STAGES} | {"frames": 35}
    meta = {"command": "python -m perf.stream_bench d", "date": "today", "hardware": "2 cores"}
    return {"meta": meta, "summary": summary, "sequences": [{}]}


def test_the_goal_is_met_at_the_bound_and_not_above_it():
    met = stream_report.section([_document(300.0)], report.table, report.fmt)
    assert "| median per-frame update (35 frames of 1 walk-arounds) | 300.0 ms | <= 300.0 ms | **met** |" in met
    missed = stream_report.section([_document(300.5)], report.table, report.fmt)
    assert any("**not met**" in line for line in missed)
    assert stream_report.section([], report.table, report.fmt) == []

"""perf/stats.py and perf/server_metrics.py: percentiles, bounded timing loops, FLOP counts, the /metrics split."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from prometheus_client.exposition import generate_latest

from perf import server_metrics
from perf.stats import count_flops, matmul_roofline, percentile, summarise_ms, time_alternating, time_calls
from service.metrics import Metrics


@pytest.mark.parametrize("q", [0, 10, 50, 90, 95, 99, 100])
def test_percentile_matches_numpy(q):
    values = list(np.random.default_rng(q).exponential(size=37))
    assert percentile(values, q) == pytest.approx(float(np.percentile(values, q)))


def test_percentile_edge_cases():
    assert math.isnan(percentile([], 50))
    assert percentile([3.0], 99) == 3.0
    with pytest.raises(ValueError, match="0..100"):
        percentile([1.0], 101)
    summary = summarise_ms([0.001, 0.003, 0.002])
    assert summary["samples"] == 3
    assert summary["median_ms"] == pytest.approx(2.0)


def test_time_calls_is_bounded_in_calls():
    calls = []
    samples = time_calls(lambda: calls.append(1), warmup=2, repeats=5, max_seconds=60)
    assert len(samples) == 5
    assert len(calls) == 7  # warm-up calls are not timed
    # A time cap of zero still makes min_repeats calls.
    assert len(time_calls(lambda: None, warmup=0, repeats=50, max_seconds=0.0, min_repeats=3)) == 3


def test_time_alternating_calls_round_robin():
    order = []
    samples = time_alternating({"a": lambda: order.append("a"), "b": lambda: order.append("b")}, warmup=1, repeats=3)
    assert order == ["a", "b"] * 4  # one warm-up round, then three timed rounds
    assert [len(v) for v in samples.values()] == [3, 3]


def test_count_flops_of_a_linear_layer():
    layer = torch.nn.Linear(16, 8)
    x = torch.randn(4, 16)
    with torch.no_grad():
        assert count_flops(lambda: layer(x)) == 2 * 4 * 16 * 8


def test_roofline_reports_both_statistics():
    result = matmul_roofline(torch.float32, size=64, repeats=2)
    assert result["size"] == 64
    assert result["gflops_best"] >= result["gflops_median"] > 0


def test_histogram_quantile_interpolates_like_prometheus():
    cumulative = [(0.1, 10.0), (0.5, 30.0), (1.0, 40.0), (math.inf, 40.0)]
    assert server_metrics.histogram_quantile(0.25, cumulative) == pytest.approx(0.1)  # rank 10: top of bucket 1
    assert server_metrics.histogram_quantile(0.5, cumulative) == pytest.approx(0.1 + 0.4 * 10 / 20)
    assert server_metrics.histogram_quantile(0.99, [(1.0, 1.0), (math.inf, 5.0)]) == 1.0  # in +Inf: top bound
    assert math.isnan(server_metrics.histogram_quantile(0.5, []))


def test_split_is_the_difference_of_two_scrapes():
    metrics = Metrics(max_batch_images=32)
    metrics.observe_request("rest", "200", 5.0)  # before the level: must not count
    metrics.observe_queue_wait(5.0)
    before = server_metrics.parse(generate_latest(metrics.registry).decode())
    for _ in range(4):
        metrics.observe_request("rest", "200", 0.04)
        metrics.observe_queue_wait(0.002)
        metrics.observe_preprocess(0.010)
    metrics.observe_request("grpc", "200", 0.03)
    metrics.observe_request("rest", "429", 0.001)
    metrics.observe_batch(2, 18, 0.05)
    metrics.observe_batch(2, 18, 0.07)
    after = server_metrics.parse(generate_latest(metrics.registry).decode())
    split = server_metrics.split(server_metrics.delta(before, after), "rest")
    assert split["queue"]["count"] == 4
    assert split["queue"]["mean_ms"] == pytest.approx(2.0)
    assert split["preprocess"]["mean_ms"] == pytest.approx(10.0)
    assert split["inference_per_batch"]["mean_ms"] == pytest.approx(60.0)
    assert split["mean_batch_images"] == 18
    assert split["mean_batch_requests"] == 2
    assert split["request"]["count"] == 5  # REST only: 4 answered + one 429
    assert split["answers_by_code"] == {"200": 4, "429": 1}
    assert 25 <= split["request"]["p50_ms"] <= 50  # inside the bucket that holds 40 ms


def test_accuracy_rows_set_each_precision_and_the_service_crops_against_fp32():
    from perf.report import accuracy_rows

    def result(precision: str, acc5: tuple[float, float], preprocess: str = "recipe") -> dict:
        per_n = {
            str(n): {"rot_acc@5": a, "rot_acc@15": 90.0, "rot_acc@30": 95.0, "sets": 5}
            for n, a in zip((2, 3), acc5, strict=True)
        }
        return {"meta": {"precision": precision, "preprocess": preprocess}, "seen": per_n}

    evals = [result("fp32", (50.0, 60.0)), result("bf16", (50.0, 59.0)), result("bf16", (49.0, 58.0), "service")]
    rows, worst = accuracy_rows(evals)
    assert [r[0] for r in rows] == ["fp32", "bf16", "bf16 + service crops"]
    assert worst["bf16"] == pytest.approx(0.5)
    assert worst["bf16 + service crops"] == pytest.approx(1.5)
    assert worst["bf16 + service crops:max_over_n"] == pytest.approx(2.0)
    assert accuracy_rows([{"meta": {"precision": "fp32"}, "seen": evals[0]["seen"]}])[0][0][0] == "fp32"  # older JSON


def test_the_accuracy_figures_name_the_box_mode_their_runs_cropped_at():
    import json
    from pathlib import Path

    from model.evaluation.comparison import BOX_NOTES
    from perf.report import render

    # The measured JSON behind docs/performance.md: evaluations from before `aden evaluate --boxes` (the mask box).
    kept = Path(__file__).resolve().parents[2] / "docs" / "performance"
    bench = json.loads((kept / "bench.json").read_text())
    evals = [json.loads((kept / f"eval-{name}.json").read_text()) for name in ("fp32", "bf16", "bf16-service")]
    assert not any("boxes" in e["meta"] for e in evals)
    text = render(bench, [], evals)
    assert "| bf16 Acc@5 vs fp32 (mean over N, worst split; mask boxes) " in text
    assert "Acc@5 vs fp32 on the recipe's (mask boxes) " in text
    assert BOX_NOTES["mask"] in text.split("## Accuracy by precision")[1].split("\n## ")[0]
    # Rows judged against fp32's at the same crops: another box mode among them is refused, not tabled.
    photos = {**evals[1], "meta": {**evals[1]["meta"], "boxes": "none"}}
    with pytest.raises(ValueError, match="different box modes"):
        render(bench, [], [evals[0], photos])


def test_the_batch_window_and_resize_notes_quote_their_runs():
    from perf.report import batch_window_notes, preprocess_notes

    def level(transport: str, concurrency: int, queue_ms: float, batch: float, images_per_s: float) -> dict:
        return {
            "transport": transport,
            "mode": "closed",
            "concurrency": concurrency,
            "images_per_s": images_per_s,
            "server": {"queue": {"mean_ms": queue_ms}, "mean_batch_images": batch},
        }

    default = {
        "meta": {"serve_args": None},
        "levels": [level("rest", 1, 0.2, 9, 110.0), level("rest", 16, 600, 26, 140.0)],
    }
    fixed = {
        "meta": {"serve_args": "--batch-window fixed"},
        "levels": [level("rest", 1, 5.4, 9, 100.0), level("rest", 16, 610, 26.5, 138.0)],
    }
    (note,) = batch_window_notes([default, fixed])
    assert "REST c=1 queue wait 0.2 ms against 5.4 ms; REST c=16 batches of 26 images against 26.5, 140.0" in note
    assert batch_window_notes([default]) == []
    rows = [
        {"size": "640x480", "path": "service (draft decode, torch's crop and resize)", "median_ms": 2.0},
        {"size": "640x480", "path": "draft decode + Pillow's crop and resize (before)", "median_ms": 2.3},
    ]
    (note,) = preprocess_notes({"preprocess": rows})
    assert "640x480 2.0 ms against 2.3 ms" in note
    assert preprocess_notes({}) == []


def test_the_spin_note_adopts_spinning_only_where_every_level_gains():
    from perf.report import spin_notes

    def level(concurrency: int, p50: float, infer: float, images_per_s: float) -> dict:
        return {
            "transport": "rest",
            "mode": "closed",
            "concurrency": concurrency,
            "images_per_s": images_per_s,
            "latency_ms": {"p50": p50},
            "server": {"inference_per_batch": {"mean_ms": infer}},
        }

    def loadtest(serve_args: str | None, c1: tuple, c16: tuple) -> dict:
        return {"meta": {"serve_args": serve_args}, "levels": [level(1, *c1), level(16, *c16)]}

    default = loadtest(None, (90.0, 70.0, 80.0), (1200.0, 300.0, 120.0))
    slower_under_load = loadtest("--onnx-spin within-runs", (85.0, 66.0, 85.0), (1400.0, 340.0, 100.0))
    (note,) = spin_notes([default, slower_under_load])
    assert "REST c=1 p50 85.0 ms against 90.0 ms (inference 66.0 against 70.0 ms)" in note
    assert "REST c=16 100.0 images/s against 120.0" in note
    assert "so it stays off" in note
    faster = loadtest("--onnx-spin within-runs", (85.0, 66.0, 85.0), (1100.0, 280.0, 130.0))
    assert "it gains at every level measured" in spin_notes([default, faster])[0]
    assert spin_notes([default]) == []


def test_the_served_forward_says_how_it_was_taken():
    from perf.report import served_forward_context

    ref = {"forward": {"samples": 60, "median_ms": 58.0}, "throughput": [{"sets": 1, "median_ms": 53.6}]}
    assert served_forward_context(ref) == (
        " (median of 60 calls, each after the request's decoding; back to back, without decoding between: 53.6 ms)"
    )
    assert served_forward_context({}) == ""


def test_the_served_forward_is_the_median_of_every_runs_median():
    from perf.report import served_forward_runs

    def bench(median: float, date: str, gflops: float) -> dict:
        return {
            "meta": {"date": date},
            "service_reference": {"forward": {"median_ms": median}},
            "roofline": {"fp32": {"gflops_median": gflops}},
        }

    one = bench(74.0, "10:45", 116.0)
    assert served_forward_runs(one, []) == (74.0, "")
    value, note = served_forward_runs(one, [bench(52.6, "08:57", 157.0)])
    assert value == (74.0 + 52.6) / 2
    assert note == (
        "; the median of 2 runs' medians: 74.0 ms at 10:45, fp32 matmul 116 GFLOP/s; "
        "52.6 ms at 08:57, fp32 matmul 157 GFLOP/s"
    )
    value, _ = served_forward_runs(one, [bench(52.6, "08:57", 157.0), bench(58.0, "11:00", 150.0)])
    assert value == 58.0  # odd count: the middle run, not the mean
    assert served_forward_runs({"meta": {}}, []) == (None, "")

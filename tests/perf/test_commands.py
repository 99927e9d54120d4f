"""`aden loadtest` against a real loopback server (tiny model, REST and gRPC), `aden bench` at toy sizes, and
`aden perf-report` on what they wrote. No timed assertions: the goals are judged by the benchmark, not here."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from model.aden import ADen
from model.checkpoint import load_checkpoint, save_checkpoint
from model.cli import main
from model.config import tiny
from model.fast_path import resolve_precision
from model.hardware import bf16_supported
from perf import suites
from tests.service.conftest import ServerThread, settings_for


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("weights") / "tiny.safetensors", ADen(tiny().model))


@pytest.fixture(scope="module")
def server(checkpoint):
    running = ServerThread(settings_for(checkpoint, max_queue_delay_ms=5)).start()
    yield running
    running.stop()


def test_loadtest_over_rest_and_grpc_reads_the_server_split(server, tmp_path):
    out = tmp_path / "lt.json"
    code = main(
        ["loadtest", "--url", server.url, "--grpc", server.grpc_target, "--transport", "both",
         "--concurrency", "1", "3", "--rates", "20", "--arrivals", "constant", "--requests", "6", "--duration", "20",
         "--warmup", "1", "--views", "2-4", "--size", "320x240", "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    document = json.loads(out.read_text())
    assert document["meta"]["model"]["preset"] == "tiny"
    assert document["meta"]["model"]["precision"] == resolve_precision("auto")  # the server's default
    levels = document["levels"]
    assert [(r["transport"], r["mode"]) for r in levels] == [("rest", "closed")] * 2 + [("rest", "open")] + [
        ("grpc", "closed")
    ] * 2 + [("grpc", "open")]
    for row in levels:
        assert row["requests"] == row["ok"] == 6, row["errors"]
        assert row["images_per_s"] == pytest.approx(row["sets_per_s"] * 3, rel=0.01)  # 2, 3, 4 images in turn
        server_side = row["server"]
        # Exactly this level's requests, read from the difference of two /metrics scrapes.
        assert server_side["queue"]["count"] == 6
        assert server_side["preprocess"]["count"] == 6
        assert server_side["request"]["count"] == 6
        assert server_side["answers_by_code"] == ({"200": 6} if row["transport"] == "rest" else {"OK": 6})
        assert server_side["batches"] >= 1
        assert 2 <= server_side["mean_batch_images"] <= 32
        assert row["latency_ms"]["p50"] <= row["latency_ms"]["p99"]
    with out.with_suffix(".csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 6
    assert {r["level"] for r in rows} == {"1", "3", "20.0"}


def test_loadtest_counts_refusals_by_status(server, tmp_path):
    out = tmp_path / "refused.json"
    key = "k" * 20  # the server wants no key; a wrong port is what fails here
    code = main(
        ["loadtest", "--url", "http://127.0.0.1:9", "--concurrency", "1", "--requests", "2", "--warmup", "0",
         "--views", "2", "--size", "64x48", "--api-key", key, "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    row = json.loads(out.read_text())["levels"][0]
    assert row["ok"] == 0
    assert row["errors"] == {"connection": 2}
    assert "server" not in row  # no /metrics to read


def test_the_fast_path_table_leaves_bf16_out_where_the_cpu_lacks_it(checkpoint):
    # Either host: without native bf16 the torch path adopted is fp32 folded, and no emulated bf16 row is timed.
    rows = suites.fast_path_ablation(
        lambda: load_checkpoint(checkpoint), views=2, repeats=1, max_seconds=0.1, threads=1, compile=False,
        bf16_native=False,
    )  # fmt: skip
    names = [r["name"] for r in rows]
    assert not any("bf16" in name for name in names)
    assert [n for n in names if n.endswith("adopted)")] == [
        "+ BatchNorm folded into the convs (exact; the torch path, adopted)"
    ]
    assert "adopted, input 128 px (needs retraining)" in names
    assert all("median_ms" in r for r in rows), [r.get("error") for r in rows]


def test_bench_and_report_at_toy_sizes(checkpoint, tmp_path):
    bench = tmp_path / "bench.json"
    code = main(
        ["bench", "--out", str(bench), "--presets", "tiny", "--n", "2", "3", "--m", "50", "--repeats", "2",
         "--max-seconds", "0.2", "--grid-size", "2000", "--head-preset", "tiny", "--roofline-size", "64",
         "--large-jpeg", "400x300", "--checkpoint", str(checkpoint), "--views", "3", "--max-sets", "2",
         "--threads", "1"]
    )  # fmt: skip
    assert code == 0
    results = json.loads(bench.read_text())
    assert {r["n"] for r in results["forward"] if r["sweep"] == "n"} == {2, 3}
    # bf16 is timed by default only where it is native: emulated, it runs about 400x slower than fp32.
    native = bf16_supported()
    assert {r["precision"] for r in results["forward"]} == ({"fp32", "bf16", "bf16-all"} if native else {"fp32"})
    assert ("bf16" in results["roofline"]) == native
    assert all(r["gflop"] > 0 and r["of_fp32_roofline"] > 0 for r in results["forward"])
    assert results["heads"][0]["grid_size"] == 2000
    stages = {r["stage"]: r for r in results["profile"]}
    assert list(stages) == ["backbone", "fusion", "generator", "discriminator", "ranking and modes", "whole call"]
    assert all(r["median_ms"] > 0 and r["floor_ms"] >= 0 for r in stages.values())
    assert stages["whole call"]["gflop"] >= stages["backbone"]["gflop"] > 0
    assert {r["size"] for r in results["preprocess"]} == {"640x480", "400x300"}
    assert results["fast_path"][0]["speedup"] == 1.0
    assert not any("error" in r for r in results["fast_path"])
    assert [t["images"] for t in results["service_reference"]["throughput"]] == [3, 6]
    assert {r["path"] for r in results["preprocess"]} >= {"draft decode alone (the floor)", "full decode"}
    contention = results["contention"]
    assert (contention["sets"], contention["images"]) == (2, 6)
    cases = {r["case"]: r for r in contention["rows"]}
    assert len(cases) == 6
    assert "forward" not in cases["decode alone (the pool, no forward)"]
    assert all(r["span"]["median_ms"] > 0 for r in contention["rows"])
    # The torch.compile table (`--compile`, minutes on the served model) rendered from a row of its shape.
    timing = {"median_ms": 40.0, "p90_ms": 41.0}
    results["compiled_forward"] = {
        "warmup_compile_s": 60.0,
        "graphs_after_warmup": 8,
        "graphs_at_end": 8,
        "rows": [{"n": 9, "precision": "bf16", "eager": {**timing, "median_ms": 55.0}, "compiled": timing,
                  "speedup": 55 / 40}],
    }  # fmt: skip
    # runtime auto's choice as a MobileNetV2 checkpoint on a CPU without native bf16 records it.
    assert results["service_reference"]["runtime_timings_ms"] == {}  # the tiny CNN: torch, nothing measured
    results["service_reference"]["runtime_timings_ms"] = {"onnxruntime": 55.0, "torch": 62.0}
    bench.write_text(json.dumps(results))
    report = tmp_path / "performance.md"
    assert main(["perf-report", "--bench", str(bench), "--out", str(report)]) == 0
    text = report.read_text()
    assert "| same, with torch.compile (opt-in: ADEN_COMPILE=true) | 40.0 ms (eager 55.0 ms in the same run)" in text
    assert "compiled 8 graphs in 60.0 s; the N below added 0 more" in text
    assert "## Goals (issues 6 and 32)" in text
    assert (
        "(runtime auto timed one set of 9 at start: onnxruntime 55.0 ms, torch 62.0 ms; it serves the faster)" in text
    )
    runtime, precision = results["service_reference"]["runtime"], results["service_reference"]["precision"]
    bound = 60 if precision == "fp32" else 50  # issue 32's bound in fp32, issue 6's with native bf16
    views = results["service_reference"]["views"]
    assert f"| the served forward, {views} images ({runtime}, {precision}; " in text
    assert f"| <= {bound} ms |" in text
    assert "## Where the time goes: the served forward stage by stage, against the fp32 roofline" in text
    whole = stages["whole call"]
    assert f"| whole call | {whole['median_ms']:,.1f} | {whole['p90_ms']:,.1f} | {whole['gflop']:.3f} |" in text
    assert "do not edit by hand" in text
    assert "400x300 JPEG" in text
    assert "(the draft decode alone:" in text
    assert "## Contention: the model call beside the server's other work" in text
    assert "A batch is slower inside a busy server than alone" in text


@pytest.mark.slow  # the default suite's 6-minute budget; `make test-slow` runs it
def test_loadtest_times_its_own_reference_next_to_the_levels_it_is_asked_for(checkpoint, tmp_path):
    # A real `aden serve` child process; the reference is its model, loaded from the same flags in this process.
    out = tmp_path / "referenced.json"
    serve_args = f"--checkpoint {checkpoint} --threads 1 --preprocess-workers 1"
    code = main(
        ["loadtest", "--serve", "--serve-args", serve_args, "--concurrency", "1", "2", "--reference-at", "1",
         "--requests", "4", "--duration", "10", "--warmup", "1", "--views", "3", "--size", "160x120",
         "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    document = json.loads(out.read_text())
    first, second = document["levels"]
    assert "reference" not in second  # only the levels named
    for when in ("before", "after"):
        reference = first["reference"][when]
        assert reference["views"] == 3
        assert reference["workers"] == 1
        assert reference["preprocess_plus_forward"]["median_ms"] > 0
        assert [t["images"] for t in reference["throughput"]][:2] == [3, 6]
    bench = tmp_path / "bench.json"
    assert main(["bench", "--out", str(bench), "--skip", "sweeps", "heads", "preprocess", "fast_path", "contention",
                 "--checkpoint", str(checkpoint), "--views", "3", "--max-sets", "2", "--repeats", "2",
                 "--roofline-size", "64", "--threads", "1"]) == 0  # fmt: skip
    report = tmp_path / "performance.md"
    assert main(["perf-report", "--bench", str(bench), "--loadtest", str(out), "--out", str(report)]) == 0
    text = report.read_text()
    assert "reference timed before/after the level" in text  # the goal rows
    assert "- REST c=1: end-to-end median" in text  # the load test's own line
    assert "- REST c=2:" not in text
    assert "- Drift: the service reference timed just before and just after one load level differed by up to" in text


def test_loadtest_reference_needs_a_server_it_started(tmp_path):
    with pytest.raises(SystemExit, match="--reference-at needs --serve"):
        main(["loadtest", "--url", "http://127.0.0.1:9", "--reference-at", "1", "--out", str(tmp_path / "x.json")])


@pytest.mark.slow  # the default suite's 6-minute budget; `make test-slow` runs it
def test_loadtest_alternates_geometry_on_one_server_and_the_report_judges_its_cost(checkpoint, tmp_path):
    out = tmp_path / "geometry-cost.json"
    serve_args = f"--checkpoint {checkpoint} --threads 1 --preprocess-workers 1"
    code = main(
        ["loadtest", "--serve", "--serve-args", serve_args, "--alternate-geometry", "--rounds", "2",
         "--concurrency", "1", "--requests", "3", "--duration", "20", "--warmup", "1", "--views", "9",
         "--size", "320x240", "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    document = json.loads(out.read_text())
    rows = document["levels"]
    assert [(r["round"], r["geometry"]) for r in rows] == [(0, "off"), (0, "on"), (1, "off"), (1, "on")]
    for row in rows:
        assert row["requests"] == row["ok"] == 3, row["errors"]
        # The server's geometry stage counts the requests that asked for it, and only those.
        counted = row["server"]["geometry"]["count"]
        assert counted >= 3 if row["geometry"] == "on" else counted == 0, (row["geometry"], counted)
    from perf import geometry_cost_report, report

    text = "\n".join(geometry_cost_report.section([document], report.table, report.fmt))
    assert "REST c=1, 9 photos of 640x480: median latency with geometry on minus off" in text
    assert "**met**" in text or "**not met**" in text
    start, end = document["meta"]["host_speed_probe_ms"]  # the host's speed, and the bounds the server used
    assert min(start, end) > 0
    assert f"host speed probe {start} / {end} ms" in text
    from model.two_view.settings import SESSION_FEATURE_MAX_SIDE, SESSION_MAX_FEATURES

    assert f"features at {SESSION_FEATURE_MAX_SIDE} px, at most {SESSION_MAX_FEATURES}" in text
    assert "| photos | geometry | request (ms) | decode (ms) | features + pairs (ms) | model call (ms) |" in text
    assert "| different photographs, 320x240 | on |" in text


def test_the_geometry_cost_section_names_the_photos_each_run_sent():
    from perf.geometry_cost_report import photos_of

    assert photos_of({"size": "640x480", "images": None}) == "different photographs, 640x480"
    assert photos_of({"size": "640x480", "photos": "stereo"}) == "the stereo pair in turn, 640x480"
    walk = {"size": None, "images": ["runs/walk/vase/images/frame000001.jpg", "runs/walk/vase/images/frame000002.jpg"]}
    assert photos_of(walk) == "the photos in `runs/walk/vase/images`"


def test_stereo_views_overlap_with_image_1():
    pytest.importorskip("cv2")
    from model.multiview.so3 import angle_deg
    from perf.photos import stereo_views
    from service.geometry import match_set_pair, session_features

    views = stereo_views(4, 640, 480)
    assert views[0] == views[2]
    assert views[1] == views[3]
    assert views[0] != views[1]
    features = [session_features(view, 40_000_000, i) for i, view in enumerate(views)]
    pairs = [match_set_pair(features[0], other) for other in features[1:]]
    assert all(pair.trusted for pair in pairs)  # the set's pairs keep no homography rule: a duplicate is trusted too
    # The motorcycle pair is rectified: its rotation is the identity; a duplicate view's is too.
    assert max(angle_deg(pair.rotation, np.eye(3)) for pair in pairs) < 0.5

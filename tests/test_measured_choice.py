"""runtime auto, precision auto: the served runtime chosen by measurement (model/measured_choice.py), its verdict
cached (model/choice_cache.py), and what the server says about it. The timings are injected: no test asserts a
duration, so none depends on how busy the machine is."""

from __future__ import annotations

import copy
import json
import logging

import httpx
import pytest
import torch

import model.fast_path as fast_path
import model.measured_choice as measured_choice
from model.aden import ADen
from model.checkpoint import save_checkpoint
from model.choice_cache import VerdictCache, cache_key
from model.config import tiny
from model.inference import PosePredictor
from model.measured_choice import (
    MIN_AGREEMENT,
    REFERENCE,
    TIMED_SET_SIZES,
    Candidate,
    choose_served,
    chooses_by_measurement,
    serving_candidates,
)
from service.server import load_model
from tests.service.conftest import ServerThread, settings_for

BF16 = Candidate("torch", "bf16")
ORT = Candidate("onnxruntime", "fp32")


def tiny_model(seed: int = 0) -> ADen:
    torch.manual_seed(seed)
    return ADen(tiny().model).eval()


class Builds:
    """A `build` that counts its calls; each candidate is a copy of one fp32 model (so it agrees with the reference),
    except those named in `other_weights`, which get different weights (so their answers disagree)."""

    def __init__(self, other_weights: tuple[Candidate, ...] = ()) -> None:
        self.model = tiny_model()
        self.other_weights = other_weights
        self.built: list[Candidate] = []

    def __call__(self, candidate: Candidate) -> PosePredictor:
        self.built.append(candidate)
        model = tiny_model(seed=1) if candidate in self.other_weights else copy.deepcopy(self.model)
        return PosePredictor(model)


class Timings:
    """A `measure` that reports given medians per candidate (ms per set, every size alike) and counts its calls."""

    def __init__(self, ms: dict[Candidate, float]) -> None:
        self.ms = ms
        self.calls = 0

    def __call__(self, calls):
        self.calls += 1
        for call in calls.values():  # each timed call runs, as faster_runtime's would
            call()
        medians = {(candidate, views): self.ms[candidate] for candidate, views in calls}
        return min(medians, key=medians.__getitem__), medians


def test_a_candidate_measured_slower_is_not_chosen():
    candidates = [REFERENCE, BF16, ORT]
    predictor, verdict = choose_served(Builds(), candidates, measure=Timings({REFERENCE: 40, BF16: 50, ORT: 45}))
    assert verdict.chosen == REFERENCE
    assert verdict.by == "measurement"
    assert predictor.runtime == "torch"
    _, verdict = choose_served(Builds(), candidates, measure=Timings({REFERENCE: 40, BF16: 50, ORT: 30}))
    assert verdict.chosen == ORT
    rows = {(row["runtime"], row["precision"]): row for row in verdict.to_dict()["measured"]}
    assert rows["onnxruntime", "fp32"]["chosen"]
    assert not rows["torch", "fp32"]["chosen"]
    assert rows["torch", "bf16"]["median_ms"] == {str(views): 50 for views in TIMED_SET_SIZES}
    assert all(row["agreement"] == 1.0 and row["accurate"] for row in rows.values())


def test_a_faster_candidate_that_fails_the_accuracy_check_is_not_chosen():
    builds = Builds(other_weights=(BF16,))  # its answers are another model's
    _, verdict = choose_served(builds, [REFERENCE, BF16, ORT], measure=Timings({REFERENCE: 40, BF16: 10, ORT: 35}))
    assert verdict.chosen == ORT  # the fastest that passes
    bf16 = next(m for m in verdict.measurements if m.candidate == BF16)
    assert bf16.agreement < MIN_AGREEMENT
    assert not bf16.accurate
    _, verdict = choose_served(Builds((BF16,)), [REFERENCE, BF16], measure=Timings({REFERENCE: 40, BF16: 10}))
    assert verdict.chosen == REFERENCE  # fp32 always passes


def test_ties_go_to_fp32_and_a_lone_candidate_is_not_measured():
    _, verdict = choose_served(Builds(), [REFERENCE, BF16], measure=Timings({REFERENCE: 40, BF16: 40}))
    assert verdict.chosen == REFERENCE
    timings = Timings({REFERENCE: 40})
    _, verdict = choose_served(Builds(), [REFERENCE], measure=timings)
    assert (verdict.chosen, verdict.by, timings.calls) == (REFERENCE, "only_candidate", 0)


def test_a_candidate_that_cannot_run_is_left_out():
    builds = Builds()

    def build(candidate: Candidate) -> PosePredictor:
        if candidate == ORT:
            raise RuntimeError("export failed")
        return builds(candidate)

    _, verdict = choose_served(build, [REFERENCE, ORT, BF16], measure=Timings({REFERENCE: 40, BF16: 30}))
    assert verdict.chosen == BF16
    assert [m.candidate for m in verdict.measurements] == [REFERENCE, BF16]


def test_the_verdict_is_cached_and_a_second_start_measures_nothing(tmp_path):
    key = {"cpu": "a CPU", "checkpoint_sha256": "ab" * 32}
    candidates = [REFERENCE, BF16, ORT]
    first_builds, first_timings = Builds(), Timings({REFERENCE: 40, BF16: 35, ORT: 30})
    _, first = choose_served(first_builds, candidates, VerdictCache(tmp_path, key), first_timings)
    assert first_timings.calls == 1
    assert len(first_builds.built) == 3
    cache = VerdictCache(tmp_path, key)
    assert cache.path.is_file()
    assert cache.path.parent == tmp_path
    builds, timings = Builds(), Timings({REFERENCE: 1, BF16: 1, ORT: 1})
    predictor, again = choose_served(builds, candidates, cache, timings)
    assert timings.calls == 0
    assert builds.built == [ORT]
    assert (again.by, again.chosen) == ("cache", ORT)
    assert again.measurements == first.measurements  # the alternatives are still reported
    other = VerdictCache(tmp_path, {**key, "cpu": "another CPU"})
    assert other.path != cache.path
    assert other.read(candidates) is None


def test_a_corrupt_or_mismatched_cache_is_ignored_with_a_log_line(tmp_path, caplog):
    key = {"cpu": "a CPU", "checkpoint_sha256": "ab" * 32}
    cache = VerdictCache(tmp_path, key)
    cache.path.write_text("{not json")
    timings = Timings({REFERENCE: 40, BF16: 30})
    with caplog.at_level(logging.WARNING, logger="model.choice_cache"):
        _, verdict = choose_served(Builds(), [REFERENCE, BF16], cache, timings)
    assert timings.calls == 1
    assert verdict.chosen == BF16
    assert "ignored" in caplog.text
    assert str(cache.path) in caplog.text
    assert json.loads(cache.path.read_text())["verdict"]["chosen"] == {"runtime": "torch", "precision": "bf16"}
    record = json.loads(cache.path.read_text())
    for broken in (
        {**record, "key": {**key, "checkpoint_sha256": "cd" * 32}},  # another checkpoint's, under this name
        {**record, "format": "something else"},
        {**record, "verdict": {"chosen": {"runtime": "torch"}}},
    ):
        cache.path.write_text(json.dumps(broken))
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="model.choice_cache"):
            assert cache.read([REFERENCE, BF16]) is None
        assert "ignored" in caplog.text
    cache.path.write_text(json.dumps(record))
    assert cache.read([REFERENCE, BF16]) is not None
    assert cache.read([REFERENCE]) is None  # its choice cannot serve here (no native bf16 now)


def test_an_unwritable_cache_folder_still_serves(tmp_path, caplog):
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder")
    with caplog.at_level(logging.WARNING, logger="model.choice_cache"):
        _, verdict = choose_served(
            Builds(), [REFERENCE, BF16], VerdictCache(a_file / "cache", {}), Timings({REFERENCE: 1, BF16: 2})
        )
    assert verdict.chosen == REFERENCE
    assert "not written" in caplog.text


def test_the_candidates_follow_the_hardware_and_the_backbone(monkeypatch):
    assert chooses_by_measurement("auto", "auto", compile=False)
    for runtime, precision, compiled in [
        ("torch", "auto", False),
        ("onnxruntime", "auto", False),
        ("auto", "fp32", False),
        ("auto", "bf16", False),
        ("auto", "auto", True),
    ]:
        assert not chooses_by_measurement(runtime, precision, compiled)
    monkeypatch.setattr(fast_path, "bf16_supported", lambda: False)
    assert serving_candidates("cpu", "tiny_cnn") == [REFERENCE]  # the tiny CNN does not export
    monkeypatch.setattr(measured_choice, "onnx_exportable", lambda backbone: True)
    assert serving_candidates("cpu", "mobilenet_v2") == [REFERENCE, ORT]
    monkeypatch.setattr(fast_path, "bf16_supported", lambda: True)
    assert serving_candidates("cpu", "mobilenet_v2") == [REFERENCE, BF16, ORT]


def test_explicit_flags_skip_measuring(tmp_path, monkeypatch):
    checkpoint = save_checkpoint(tmp_path / "tiny.safetensors", tiny_model())
    monkeypatch.setattr(fast_path, "bf16_supported", lambda: True)  # two candidates on any host
    timings = Timings({REFERENCE: 40, BF16: 30})
    monkeypatch.setattr(measured_choice, "faster_runtime", lambda calls, rounds: timings(calls))
    for flags in ({"runtime": "torch"}, {"precision": "fp32"}, {"precision": "bf16"}):  # tiny CNN: no ONNX export
        predictor, info = load_model(settings_for(checkpoint, **{"runtime": "auto", "precision": "auto", **flags}))
        assert info.runtime_choice["by"] == "flags"
        assert info.runtime_choice["measured"] == []
        assert info.runtime_choice["chosen"] == {"runtime": predictor.runtime, "precision": predictor.precision}
    assert timings.calls == 0
    assert not (tmp_path / ".onnx-cache").exists()


def test_the_server_reports_the_choice_and_a_restart_reads_it(tmp_path, monkeypatch):
    checkpoint = save_checkpoint(tmp_path / "tiny.safetensors", tiny_model())
    monkeypatch.setattr(fast_path, "bf16_supported", lambda: True)  # torch bf16 is a candidate on any host
    timings = Timings({REFERENCE: 4.0, BF16: 6.5})  # bf16 measured slower
    monkeypatch.setattr(measured_choice, "faster_runtime", lambda calls, rounds: timings(calls))
    settings = settings_for(checkpoint, runtime="auto", precision="auto")
    for start in ("measured", "cached"):
        server = ServerThread(settings).start()
        try:
            described = httpx.get(f"{server.url}/v1/model", timeout=10).json()
            metrics = server.metrics()["aden_runtime_choice_ms"]
        finally:
            server.stop()
        assert (described["runtime"], described["precision"]) == ("torch", "fp32")
        choice = described["runtime_choice"]
        assert choice["by"] == ("measurement" if start == "measured" else "cache")
        assert choice["chosen"] == {"runtime": "torch", "precision": "fp32"}
        assert [(row["precision"], row["chosen"]) for row in choice["measured"]] == [("fp32", True), ("bf16", False)]
        for precision, chosen, ms in (("fp32", "true", 4.0), ("bf16", "false", 6.5)):
            accurate = next(row["accurate"] for row in choice["measured"] if row["precision"] == precision)
            for views in TIMED_SET_SIZES:
                labels = {
                    "runtime": "torch",
                    "precision": precision,
                    "images": str(views),
                    "accurate": str(accurate).lower(),
                    "chosen": chosen,
                }
                assert metrics[("aden_runtime_choice_ms", tuple(sorted(labels.items())))] == ms
    assert timings.calls == 1  # the restart read the verdict
    key = cache_key(checkpoint, "cpu", settings.resolved_threads())
    assert VerdictCache(tmp_path / ".onnx-cache", key).path.is_file()  # beside the graph cache


@pytest.mark.slow  # nine graphs exported, then timed for real: about 7 s on 2 busy cores
def test_a_real_measurement_on_onnxruntime_and_torch(tmp_path):
    """Nothing injected: ONNX Runtime's graphs are exported, both runtimes run the probe and are timed (the verdict
    is whichever was faster here; only its form is checked)."""
    pytest.importorskip("onnxruntime")
    from tests.test_onnx_runtime import small_mobilenet

    def build(candidate: Candidate) -> PosePredictor:
        return PosePredictor(small_mobilenet(), runtime=candidate.runtime, onnx_cache=tmp_path)  # fp32 both

    predictor, verdict = choose_served(build, [REFERENCE, ORT])
    assert verdict.chosen in (REFERENCE, ORT)
    assert predictor.runtime == verdict.chosen.runtime
    ort = verdict.measurements[1]
    assert ort.agreement == 1.0  # the same function, up to rounding
    assert all(ms > 0 for m in verdict.measurements for ms in m.median_ms.values())

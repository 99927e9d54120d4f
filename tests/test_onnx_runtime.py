"""The onnxruntime runtime (model/onnx_runtime.py): the same poses as the torch forward, on mixed set sizes, in
the predictor and behind a real loopback server."""

from __future__ import annotations

import copy
import importlib.util

import httpx
import numpy as np
import pytest
import torch

from model.aden import ADen
from model.checkpoint import save_checkpoint
from model.config import cpu
from model.inference import PosePredictor
from perf.photos import jpeg_views
from tests.service.conftest import ServerThread, settings_for
from tests.two_view_pairs import synthetic_pair, untrusted_pair

pytest.importorskip("onnxruntime", reason="the onnxruntime runtime comes with `pip install -e .[serve]`")


def small_mobilenet() -> ADen:
    # The served architecture (MobileNetV2; the tiny CNN's adaptive pooling does not export), made small.
    torch.manual_seed(0)
    config = cpu().model.replace(pretrained_backbone=False, image_size=64, depth=1, num_hypotheses=32)
    return ADen(config).eval()


def test_onnx_runtime_gives_the_torch_poses_on_sets_of_different_sizes():
    model = small_mobilenet()
    torch_predictor = PosePredictor(copy.deepcopy(model), fold_norms=True)
    onnx_predictor = PosePredictor(model, runtime="onnxruntime")
    assert (onnx_predictor.runtime, onnx_predictor.precision) == ("onnxruntime", "fp32")
    generator = torch.Generator().manual_seed(1)
    sets = [
        (torch.randint(0, 256, (views, 3, 64, 64), dtype=torch.uint8, generator=generator), torch.rand(views, 3))
        for views in (2, 5, 3)  # padded to 5 in one call: the mask must keep the padding out
    ]
    got = onnx_predictor.predict_prepared(sets, top_k=4)
    want = torch_predictor.predict_prepared(sets, top_k=4)
    for got_set, want_set in zip(got, want, strict=True):
        assert len(got_set) == len(want_set)
        for a, b in zip(got_set, want_set, strict=True):
            torch.testing.assert_close(a.probabilities, b.probabilities, atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(a.rotations, b.rotations, atol=1e-4, rtol=1e-4)
    if importlib.util.find_spec("cv2") is None:
        return
    # Geometry-guided ranking scores its proposal with the fused features, which the graph also returns.
    pairs = [[None, synthetic_pair(np.eye(3), [0.3, 0.0, 0.0])], None, [None, *[untrusted_pair()] * 2]]
    from model.two_view.settings import GeometrySettings

    for predictor in (onnx_predictor, torch_predictor):  # an untrained model would veto the matches
        predictor.geometry_settings = GeometrySettings(min_model_mass=0.0, min_model_ratio=0.0)
    got = onnx_predictor.predict_prepared(sets, top_k=4, geometry=pairs)
    want = torch_predictor.predict_prepared(sets, top_k=4, geometry=pairs)
    assert got[0][1].geometry_inliers == want[0][1].geometry_inliers == 200
    for got_set, want_set in zip(got, want, strict=True):
        for a, b in zip(got_set, want_set, strict=True):
            torch.testing.assert_close(a.probabilities, b.probabilities, atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(a.rotations, b.rotations, atol=1e-4, rtol=1e-4)


def test_each_graph_serves_its_own_set_size_only():
    from model.onnx_runtime import OnnxRuntimeForward

    forward = OnnxRuntimeForward(small_mobilenet(), threads=1, views=[3])
    out = forward(torch.zeros(2, 3, 3, 64, 64), torch.zeros(2, 3, 3), torch.ones(2, 3, dtype=torch.bool))
    assert out["pred_logits"].shape == (2, 3, 32)  # the number of sets is dynamic
    with pytest.raises(ValueError, match="no exported graph for sets of 5 images"):
        forward(torch.zeros(1, 5, 3, 64, 64), torch.zeros(1, 5, 3), torch.ones(1, 5, dtype=torch.bool))


def test_spinning_within_runs_is_set_on_every_session_and_changes_no_output():
    from model.onnx_runtime import OnnxRuntimeForward

    model = small_mobilenet()
    still = OnnxRuntimeForward(model, threads=1, views=[2, 3])
    spinning = OnnxRuntimeForward(model, threads=1, views=[2, 3], spin="within-runs")
    for n, session in spinning.sessions.items():
        options = session.get_session_options()
        assert options.get_session_config_entry("session.intra_op.allow_spinning") == "1"
        assert options.get_session_config_entry("session.force_spinning_stop") == "1"  # not between calls
        served = still.sessions[n].get_session_options()
        assert served.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    inputs = torch.rand(1, 3, 3, 64, 64), torch.rand(1, 3, 3), torch.ones(1, 3, dtype=torch.bool)
    assert torch.equal(spinning(*inputs)["pred_logits"], still(*inputs)["pred_logits"])
    with pytest.raises(ValueError, match="unknown onnx spin 'always'"):
        OnnxRuntimeForward(model, threads=1, views=[2], spin="always")


def test_onnx_runtime_refuses_what_it_cannot_run():
    with pytest.raises(ValueError, match="fp32 forward on the CPU"):
        PosePredictor(small_mobilenet(), precision="bf16", runtime="onnxruntime")
    with pytest.raises(ValueError, match="unknown runtime"):
        PosePredictor(small_mobilenet(), runtime="tensorrt")


def test_auto_picks_onnxruntime_only_for_the_fp32_cpu_forward_of_mobilenet(monkeypatch):
    import model.inference as inference

    cpu = torch.device("cpu")
    monkeypatch.setattr(inference, "bf16_supported", lambda: False)
    assert inference.resolve_runtime("auto", cpu, "auto", False, "mobilenet_v2") == "onnxruntime"
    assert inference.resolve_runtime("auto", cpu, "auto", True, "mobilenet_v2") == "torch"  # torch.compile
    assert inference.resolve_runtime("auto", cpu, "bf16", False, "mobilenet_v2") == "torch"
    assert inference.resolve_runtime("auto", torch.device("cuda"), "auto", False, "mobilenet_v2") == "torch"
    assert inference.resolve_runtime("auto", cpu, "auto", False, "tiny_cnn") == "torch"  # not exported
    assert inference.resolve_runtime("torch", cpu, "auto", False, "mobilenet_v2") == "torch"
    monkeypatch.setattr(inference, "bf16_supported", lambda: True)  # AMX: torch's bf16 autocast
    assert inference.resolve_runtime("auto", cpu, "auto", False, "mobilenet_v2") == "torch"


def test_the_graph_cache_serves_an_unchanged_model_and_exports_a_changed_one(tmp_path):
    from model.onnx_runtime import OnnxRuntimeForward

    cache = tmp_path / "graphs"
    first = OnnxRuntimeForward(small_mobilenet(), threads=1, views=[2, 3], cache_dir=cache)
    assert first.exported == [2, 3]
    assert len(list(cache.glob("aden-*.onnx"))) == 2
    again = OnnxRuntimeForward(small_mobilenet(), threads=1, views=[2, 3], cache_dir=cache)
    assert again.exported == []  # read from the cache, not exported
    inputs = (torch.rand(1, 3, 3, 64, 64), torch.rand(1, 3, 3), torch.ones(1, 3, dtype=torch.bool))
    torch.testing.assert_close(first(*inputs)["pred_logits"], again(*inputs)["pred_logits"])
    changed = small_mobilenet()
    with torch.no_grad():
        changed.generator.queries.weight.add_(0.1)
    tuned = OnnxRuntimeForward(changed, threads=1, views=[3], cache_dir=cache)
    assert tuned.exported == [3]  # other weights: another key, a new graph
    assert not torch.allclose(tuned(*inputs)["pred_logits"], first(*inputs)["pred_logits"])
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder")
    # A folder that cannot be made (its parent is a file; permissions would not stop root): exported, still served.
    fallback = OnnxRuntimeForward(small_mobilenet(), threads=1, views=[3], cache_dir=a_file / "graphs")
    assert fallback.exported == [3]
    torch.testing.assert_close(fallback(*inputs)["pred_logits"], first(*inputs)["pred_logits"])


def test_a_server_on_the_onnxruntime_runtime_answers(tmp_path):
    checkpoint = save_checkpoint(tmp_path / "small.safetensors", small_mobilenet())
    server = ServerThread(settings_for(checkpoint, runtime="onnxruntime")).start()
    try:
        described = httpx.get(f"{server.url}/v1/model", timeout=10).json()
        assert (described["runtime"], described["precision"]) == ("onnxruntime", "fp32")
        assert len(list((tmp_path / ".onnx-cache").glob("aden-*.onnx"))) == 9  # next to the checkpoint: N = 2..10
        files = [("images", (f"{i}.jpg", data, "image/jpeg")) for i, data in enumerate(jpeg_views(3, 96, 72))]
        answer = httpx.post(f"{server.url}/v1/poses", files=files, data={"top_k": "2"}, timeout=30)
        assert answer.status_code == 200, answer.text
        images = answer.json()["images"]
        assert len(images) == 3
        assert all(len(image["hypotheses"]) == 2 for image in images[1:])
    finally:
        server.stop()


@pytest.mark.slow  # the default suite's 6-minute budget; `make test-slow` runs it
def test_auto_keeps_onnxruntime_only_where_it_is_measured_faster(monkeypatch, tmp_path):
    from model import inference

    monkeypatch.setattr(inference, "bf16_supported", lambda: False)  # the flags allow ONNX Runtime on any host
    measured = PosePredictor(small_mobilenet(), runtime="auto", onnx_cache=tmp_path)
    assert measured.runtime in ("onnxruntime", "torch")
    assert sorted(measured.runtime_timings_ms) == ["onnxruntime", "torch"]
    assert all(ms > 0 for ms in measured.runtime_timings_ms.values())
    sets = [(torch.randint(0, 256, (3, 3, 64, 64), dtype=torch.uint8), torch.rand(3, 3))]
    want = PosePredictor(small_mobilenet(), fold_norms=True).predict_prepared(sets, top_k=3)[0]
    for verdict in ("torch", "onnxruntime"):
        monkeypatch.setattr(inference, "faster_runtime", lambda calls, v=verdict: (v, dict.fromkeys(calls, 1.0)))
        predictor = PosePredictor(small_mobilenet(), runtime="auto", onnx_cache=tmp_path)  # graphs from the cache
        assert predictor.runtime == verdict
        assert (predictor._onnx is None) == (verdict == "torch")
        for a, b in zip(predictor.predict_prepared(sets, top_k=3)[0], want, strict=True):
            torch.testing.assert_close(a.probabilities, b.probabilities, atol=1e-4, rtol=1e-4)

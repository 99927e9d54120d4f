"""The int8 backbone (model/onnx_int8.py): a tiny quantization round trip, the graph's refusal of other weights,
the accuracy gate that keeps a failing int8 out of runtime auto's candidates, and the CLI flags. No timings."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

import model.measured_choice as measured_choice
import model.onnx_int8 as onnx_int8
from model.aden import ADen
from model.checkpoint import save_checkpoint
from model.cli import build_parser
from model.config import cpu
from model.inference import PosePredictor
from model.measured_choice import REFERENCE, Candidate, serving_candidates
from model.onnx_int8 import (
    Int8Unavailable,
    accuracy_verdict,
    build_int8_graph,
    file_sha256,
    graph_path,
    int8_accepted,
    load_int8_session,
    write_record,
)

pytest.importorskip("onnxruntime", reason="int8 runs on onnxruntime: `pip install -e .[serve]`")

INT8 = Candidate("onnxruntime", "int8")
ORT = Candidate("onnxruntime", "fp32")


def small_mobilenet(seed: int = 0) -> ADen:
    torch.manual_seed(seed)
    config = cpu().model.replace(pretrained_backbone=False, image_size=64, depth=1, num_hypotheses=32)
    return ADen(config).eval()


@pytest.fixture(scope="module")
def quantized(tmp_path_factory):
    """A small MobileNetV2 checkpoint, its int8 graph in a cache folder (calibrated on 8 random crops)."""
    folder = tmp_path_factory.mktemp("int8")
    checkpoint = save_checkpoint(folder / "small.safetensors", small_mobilenet())
    cache = folder / "cache"
    crops = np.random.default_rng(0).standard_normal((8, 3, 64, 64)).astype(np.float32)
    original = onnx_int8.calibration_crops
    onnx_int8.calibration_crops = lambda root, size, count: crops
    try:
        path = build_int8_graph(small_mobilenet(), checkpoint, cache, "unused")
    finally:
        onnx_int8.calibration_crops = original
    return checkpoint, cache, path


def test_the_int8_graph_serves_and_records_its_weights(quantized):
    checkpoint, cache, path = quantized
    assert path == graph_path(cache, file_sha256(checkpoint))
    session = load_int8_session(cache, file_sha256(checkpoint), threads=1)
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["source_sha256"] == file_sha256(checkpoint)
    assert "QDQ" in meta["quantization"]
    ops = {node.op_type for node in __import__("onnx").load(str(path)).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    predictor = PosePredictor.from_checkpoint(checkpoint, runtime="onnxruntime", precision="int8", onnx_cache=cache)
    assert (predictor.runtime, predictor.precision) == ("onnxruntime", "int8")
    reference = PosePredictor.from_checkpoint(checkpoint, precision="fp32")
    generator = torch.Generator().manual_seed(1)
    sets = [
        (torch.randint(0, 256, (views, 3, 64, 64), dtype=torch.uint8, generator=generator), torch.rand(views, 3))
        for views in (2, 4)
    ]
    got, want = predictor.predict_prepared(sets, top_k=3), reference.predict_prepared(sets, top_k=3)
    for got_set, want_set in zip(got, want, strict=True):
        assert len(got_set) == len(want_set)
        for a, b in zip(got_set, want_set, strict=True):
            assert a.rotations.shape == b.rotations.shape
            assert torch.isfinite(a.probabilities).all()


def test_a_graph_made_from_other_weights_is_refused(quantized, tmp_path):
    _, cache, path = quantized
    other = save_checkpoint(tmp_path / "other.safetensors", small_mobilenet(seed=1))
    shutil.copy(path, graph_path(cache, file_sha256(other)))  # the right name, the wrong weights inside
    with pytest.raises(Int8Unavailable, match="other weights"):
        load_int8_session(cache, file_sha256(other), threads=1)
    with pytest.raises(Exception, match="other weights"):
        PosePredictor.from_checkpoint(other, runtime="onnxruntime", precision="int8", onnx_cache=cache)
    with pytest.raises(Int8Unavailable, match="aden quantize"):
        load_int8_session(tmp_path / "empty", file_sha256(other), threads=1)
    with pytest.raises(ValueError, match="onnxruntime"):
        PosePredictor(small_mobilenet(), precision="int8")  # torch has no int8


def results(seen: float, unseen: float) -> dict:
    return {"seen": {"2": {"rot_acc@15": seen}, "3": {"rot_acc@15": seen}}, "unseen": {"2": {"rot_acc@15": unseen}}}


def test_the_accuracy_gate_keeps_a_failing_int8_out_of_auto(tmp_path, monkeypatch):
    sha = "ab" * 32
    cache = tmp_path / "cache"
    verdict = accuracy_verdict([(results(50.0, 40.0), results(49.6, 39.8))])
    assert verdict["passed"]
    assert verdict["groups"]["seen (?)"]["drop"] == pytest.approx(0.4)
    failing = accuracy_verdict([(results(50.0, 40.0), results(49.9, 39.4))])  # unseen drops 0.6 points
    assert not failing["passed"]
    assert not int8_accepted(cache, sha)  # no record, no graph
    write_record(cache, sha, verdict, [])
    assert not int8_accepted(cache, sha)  # a passing record without its graph
    graph_path(cache, sha).write_bytes(b"graph")
    assert int8_accepted(cache, sha)
    assert not int8_accepted(cache, "cd" * 32)  # another checkpoint's record
    write_record(cache, sha, failing, [])
    assert not int8_accepted(cache, sha)
    onnx_int8.record_path(cache, sha).write_text("{not json")
    assert not int8_accepted(cache, sha)

    monkeypatch.setattr(measured_choice, "onnx_exportable", lambda backbone: True)
    monkeypatch.setattr(measured_choice, "resolve_precision", lambda choice, device: "fp32")
    assert serving_candidates("cpu", "mobilenet_v2") == [REFERENCE, ORT]
    assert serving_candidates("cpu", "mobilenet_v2", int8_accepted=False) == [REFERENCE, ORT]
    assert serving_candidates("cpu", "mobilenet_v2", int8_accepted=True) == [REFERENCE, ORT, INT8]
    assert serving_candidates("cuda", "mobilenet_v2", int8_accepted=True) == [REFERENCE]


def test_the_server_offers_int8_only_with_a_passing_record(tmp_path, monkeypatch):
    import service.server as server
    from tests.service.conftest import settings_for

    checkpoint = save_checkpoint(tmp_path / "small.safetensors", small_mobilenet())
    offered = []

    def choose(build, candidates, cache):
        offered.append(list(candidates))
        return build(REFERENCE), measured_choice.Verdict(REFERENCE, "measurement")

    monkeypatch.setattr(server, "choose_served", choose)
    monkeypatch.setattr(server, "int8_accepted", lambda folder, sha: False)
    server.load_model(settings_for(checkpoint, runtime="auto", precision="auto"))
    monkeypatch.setattr(server, "int8_accepted", lambda folder, sha: True)
    server.load_model(settings_for(checkpoint, runtime="auto", precision="auto"))
    assert INT8 not in offered[0]
    assert offered[1][-1] == INT8


def test_the_cli_flags(tmp_path, capsys):
    args = build_parser(["evaluate"]).parse_args(
        ["evaluate", "--data", "d", "--out", "o.json", "--runtime", "onnxruntime", "--precision", "int8"]
    )
    assert (args.runtime, args.precision) == ("onnxruntime", "int8")
    from model.evaluation.cli import run as evaluate

    checkpoint = save_checkpoint(tmp_path / "small.safetensors", small_mobilenet())
    args = build_parser(["evaluate"]).parse_args(
        ["evaluate", "--data", "d", "--out", "o.json", "--precision", "int8", "--checkpoint", str(checkpoint)]
    )
    with pytest.raises(SystemExit, match="--runtime onnxruntime"):
        evaluate(args)
    args.runtime, args.onnx_cache = "onnxruntime", tmp_path / "empty"
    with pytest.raises(SystemExit, match="aden quantize"):
        evaluate(args)

    from model.quantize_cli import run as quantize

    cache = tmp_path / "cache"
    graph_path(cache, file_sha256(checkpoint)).parent.mkdir(parents=True)
    graph_path(cache, file_sha256(checkpoint)).write_bytes(b"graph")
    fp32, int8 = tmp_path / "fp32.json", tmp_path / "int8.json"
    for path, precision, acc in ((fp32, "fp32", 50.0), (int8, "int8", 49.0)):
        meta = {
            "precision": precision,
            "runtime": "onnxruntime",
            "split": "val",
            "checkpoint_sha256": file_sha256(checkpoint),
        }
        path.write_text(json.dumps({**results(acc, acc), "meta": meta}))
    argv = ["quantize", "--checkpoint", str(checkpoint), "--onnx-cache", str(cache), "--accept", str(fp32), str(int8)]
    assert quantize(build_parser(argv).parse_args(argv)) == 0
    assert "FAILS" in capsys.readouterr().out
    assert not int8_accepted(cache, file_sha256(checkpoint))
    argv[-1] = str(fp32)
    with pytest.raises(SystemExit, match="onnxruntime int8"):
        quantize(build_parser(argv).parse_args(argv))

    from service.settings import ServiceSettings

    assert ServiceSettings(precision="int8", runtime="onnxruntime").precision == "int8"

"""The Python client (sync and async, REST and gRPC) and `aden estimate` against one real server on loopback."""

from __future__ import annotations

import asyncio
import json
import socket

import numpy as np
import pytest

from model.cli import main
from model.inference import MAX_IMAGES, MIN_IMAGES
from service.client import AsyncGrpcClient, AsyncRestClient, GrpcClient, PoseServiceError, RestClient, connect
from service.client import inputs as client_inputs
from service.client.export import read_colmap, read_nerfstudio
from service.client.results import from_json

NAMES = ["chelsea.jpg", "coffee.jpg", "right.webp"]


@pytest.fixture(scope="module")
def photo_paths(photos, tmp_path_factory):
    folder = tmp_path_factory.mktemp("photos")
    paths = []
    for name in NAMES:
        (folder / name).write_bytes(photos[name])
        paths.append(folder / name)
    return paths


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_client_limits_match_the_model():
    assert (client_inputs.MIN_IMAGES, client_inputs.MAX_IMAGES) == (MIN_IMAGES, MAX_IMAGES)


def test_sync_rest_and_grpc_clients_give_the_same_typed_answer(server, photo_paths):
    boxes = [None, [50, 40, 550, 380], None]
    with RestClient(server.url) as rest, GrpcClient(server.grpc_target) as grpc_client:
        assert rest.ready()
        assert grpc_client.ready()
        assert rest.model()["preset"] == "tiny"
        a = rest.estimate(photo_paths, boxes=boxes, top_k=3, request_id="client-rest-1")
        b = grpc_client.estimate(photo_paths, boxes=boxes, top_k=3, request_id="client-grpc-1", timeout_s=30)
    assert (a.transport, b.transport) == ("rest", "grpc")
    assert (a.request_id, b.request_id) == ("client-rest-1", "client-grpc-1")
    assert [i.name for i in a.images] == NAMES
    assert a.model == b.model
    assert a.model.preset == "tiny"
    assert len(a.images[0].hypotheses) == 1
    assert np.allclose(a.images[0].best.rotation, np.eye(3))
    assert np.allclose(a.images[0].best.camera_center, [0, 0, -1])
    for x, y in zip(a.images, b.images, strict=True):
        assert len(x.hypotheses) == len(y.hypotheses)
        for hx, hy in zip(x.hypotheses, y.hypotheses, strict=True):
            assert np.allclose(hx.rotation, hy.rotation, atol=1e-4)
            assert np.allclose(hx.translation, hy.translation, atol=1e-4)
            assert hx.probability == pytest.approx(hy.probability, abs=1e-5)
    probabilities = [h.probability for h in a.images[1].hypotheses]
    assert len(probabilities) == 3
    assert probabilities == sorted(probabilities, reverse=True)
    assert a.timing.total_s >= a.timing.inference_s > 0
    assert [(m.probability, m.size) for m in a.images[0].modes] == [(1.0, 1)]
    for x, y in zip(a.images, b.images, strict=True):
        assert 1 <= len(x.modes) == len(y.modes) <= 8
        for mx, my in zip(x.modes, y.modes, strict=True):
            assert np.allclose(mx.rotation, my.rotation, atol=1e-4)
            assert np.allclose(mx.translation, my.translation, atol=1e-4)
            assert mx.probability == pytest.approx(my.probability, abs=1e-5)
            assert mx.spread_deg == pytest.approx(my.spread_deg, abs=1e-3)
            assert mx.size == my.size
        assert sum(m.probability for m in x.modes) <= 1 + 1e-6
        assert x.mass_within_15deg == pytest.approx(y.mass_within_15deg, abs=1e-6)
        assert x.symmetric is y.symmetric
    assert a.confidence == pytest.approx(min(i.mass_within_15deg for i in a.images[1:]), abs=1e-7)
    assert b.confidence == pytest.approx(a.confidence, abs=1e-6)


def test_async_clients(server, photos):
    images = [photos["astronaut.jpg"], photos["left.png"]]

    async def both():
        async with AsyncRestClient(server.url) as rest, AsyncGrpcClient(server.grpc_target) as grpc_client:
            assert await rest.ready()
            assert await grpc_client.ready()
            answers = await asyncio.gather(rest.estimate(images, top_k=2), grpc_client.estimate(images, top_k=2))
        async with connect(server.grpc_target, grpc=True, asynchronous=True) as chosen:
            assert isinstance(chosen, AsyncGrpcClient)
        return answers

    a, b = asyncio.run(both())
    assert [i.name for i in a.images] == ["image0", "image1"]
    assert np.allclose(a.images[1].best.rotation, b.images[1].best.rotation, atol=1e-4)
    with connect(server.url) as chosen:
        assert isinstance(chosen, RestClient)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"images": ["one.jpg"]}, "give 2-10 photos"),
        ({"images": [b"x"] * 11}, "give 2-10 photos"),
        ({"images": ["/no/such/photo.jpg", b"x"]}, "no such file"),
        ({"images": [b"x", b""]}, "image 1 (image1) is empty"),
        ({"images": [b"x", b"y"], "boxes": [None]}, "one box (or None) per image"),
        ({"images": [b"x", b"y"], "boxes": [None, [1, 2, 3]]}, "4 finite numbers"),
        ({"images": [b"x", b"y"], "boxes": [None, [10, 2, 3, 40]]}, "x0 < x1"),
        ({"images": [b"x", b"y"], "top_k": 0}, "top_k must be a positive integer"),
        ({"images": "a.jpg"}, "not a single one"),
    ],
)
def test_bad_input_is_refused_before_sending(kwargs, message):
    with RestClient("http://127.0.0.1:9") as client, pytest.raises(PoseServiceError) as caught:
        client.estimate(**kwargs)
    assert caught.value.code == "bad_input"
    assert message in caught.value.message


def test_server_errors_and_unreachable_servers_are_typed(server, photos):
    images = [photos["chelsea.jpg"], photos["coffee.jpg"]]
    with RestClient(server.url) as rest, GrpcClient(server.grpc_target) as grpc_client:
        for client, status in ((rest, 422), (grpc_client, "INVALID_ARGUMENT")):
            with pytest.raises(PoseServiceError) as caught:
                client.estimate(images, top_k=100_000)
            assert caught.value.code == "invalid_argument"
            assert caught.value.status == status
            assert caught.value.request_id
    port = _free_port()
    for client in (RestClient(f"http://127.0.0.1:{port}"), GrpcClient(f"127.0.0.1:{port}", timeout_s=3)):
        with client, pytest.raises(PoseServiceError) as caught:
            client.estimate(images)
        assert caught.value.code in {"connection", "unavailable"}
        assert caught.value.retryable
    with pytest.raises(PoseServiceError, match="http:// or https://"):
        RestClient("localhost:8000")
    with pytest.raises(PoseServiceError, match="host:port"):
        GrpcClient("http://localhost:50051")


def test_estimate_cli_table_json_and_exports(server, photo_paths, tmp_path, capsys):
    paths = [str(p) for p in photo_paths]
    assert main(["estimate", *paths, "--url", server.url, "--top-k", "2"]) == 0
    table = capsys.readouterr().out
    assert "over rest" in table
    assert "0: chelsea.jpg" in table
    assert "2: right.webp" in table
    hypothesis_rows = [
        line for line in table.splitlines() if "°" in line and "spread" not in line and "mass" not in line
    ]
    assert len(hypothesis_rows) == 1 + 2 + 2
    assert table.count("modes: mass within 15° of the best") == 3
    assert len([line for line in table.splitlines() if "spread" in line]) >= 3  # at least one mode a photo
    assert "set confidence" in table

    assert main(["estimate", *paths, "--grpc", "--target", server.grpc_target, "--json", "--top-k", "2"]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["transport"] == "grpc"
    assert [i["name"] for i in answer["images"]] == NAMES
    assert 0 <= answer["confidence"] <= 1
    assert all(i["modes"] and set(i["modes"][0]) >= {"probability", "spread_deg", "size"} for i in answer["images"])
    best = [np.array(i["hypotheses"][0]["rotation"]) for i in answer["images"]]

    for fmt in ("colmap", "nerfstudio"):
        out = tmp_path / fmt
        argv = ["estimate", *paths, "--url", server.url, "--export", fmt, str(out), "--boxes", "[null, null, null]"]
        assert main(argv) == 0
        frames = read_colmap(out / "sparse" / "0") if fmt == "colmap" else read_nerfstudio(out)
        assert [f.name for f in frames] == NAMES
        assert sorted(p.name for p in (out / "images").iterdir()) == sorted(NAMES)
        for frame, rotation in zip(frames, best, strict=True):
            assert np.allclose(frame.rotation, rotation, atol=1e-4)
        assert frames[0].intrinsics.width == 451
        assert frames[0].intrinsics.height == 300
    assert (tmp_path / "colmap" / "sparse" / "0" / "points3D.txt").is_file()
    plot = tmp_path / "plot.png"
    argv = ["estimate", *paths, "--url", server.url, "--plot", str(plot), "--ground-truth", str(tmp_path / "colmap")]
    assert main([*argv, "--top-k", "10"]) == 0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    capsys.readouterr()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--export", "ply", "out"], "--export FORMAT must be colmap or nerfstudio"),
        (["--boxes", "[null"], "--boxes is not valid JSON"),
        (["--boxes", "[null]"], "one box (or None) per image"),
        (["--target", "127.0.0.1:1"], "--target is for gRPC"),
        (["--ground-truth", "/no/such/truth.json"], "no such file or folder"),
    ],
)
def test_estimate_cli_bad_arguments(photo_paths, extra, message, capsys):
    assert main(["estimate", *map(str, photo_paths[:2]), "--url", "http://127.0.0.1:9", *extra]) == 2
    assert message in capsys.readouterr().err


def test_estimate_cli_connection_error_exit_1(photo_paths, capsys):
    assert main(["estimate", *map(str, photo_paths[:2]), "--url", f"http://127.0.0.1:{_free_port()}"]) == 1
    assert "cannot reach the pose service" in capsys.readouterr().err


def _answer(**image_fields) -> dict:
    identity = {"rotation": np.eye(3).tolist(), "quaternion_xyzw": [0, 0, 0, 1], "translation": [0, 0, 1]}
    return {
        "request_id": "r",
        "images": [{"index": 0, "hypotheses": [{**identity, "probability": 1.0}], **image_fields}],
        "model": {"name": "aden", "version": "v", "preset": "tiny"},
        "timing": {"queue_seconds": 0, "preprocess_seconds": 0, "inference_seconds": 0, "total_seconds": 0},
    }


def test_answers_without_modes_parse_and_malformed_modes_are_refused():
    old = from_json(_answer())  # a server from before modes
    assert old.images[0].modes == []
    assert old.images[0].mass_within_15deg is None
    assert old.confidence is None
    identity = {"rotation": np.eye(3).tolist(), "quaternion_xyzw": [0, 0, 0, 1], "translation": [0, 0, 1]}
    mode = {**identity, "probability": 1.0, "spread_deg": 0.0, "size": 1}
    new = from_json({**_answer(modes=[mode], mass_within_15deg=1.0, symmetric=False), "confidence": 1.0})
    assert new.images[0].modes[0].size == 1
    assert new.images[0].symmetric is False
    assert new.confidence == 1.0
    for bad in ({"modes": [{**mode, "size": 0}]}, {"mass_within_15deg": "high"}, {"symmetric": "yes"}):
        with pytest.raises(PoseServiceError, match="expected layout"):
            from_json(_answer(**bad))

"""REST and gRPC against one real server: same poses, batching across requests and transports, ids, health."""

from __future__ import annotations

import asyncio
import json
import logging

import grpc
import httpx
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

from model.checkpoint import RankingChoice, write_calibrated, write_ranking
from model.geometry import CAMERA_CONVENTION
from model.photos_temperature import write_photos_temperature
from service.grpc_stubs import pose_service_pb2_grpc as pb_grpc
from service.metrics import FAMILIES
from tests.service.conftest import (
    ServerThread,
    grpc_poses,
    grpc_request,
    grpc_stub,
    post_poses,
    rest_poses,
    settings_for,
)


def test_rest_answer_has_the_contracts_fields(server, photos):
    images = [("a.jpg", photos["chelsea.jpg"]), ("b.png", photos["left.png"]), ("c.webp", photos["right.webp"])]
    response = post_poses(server.url, images, top_k=3, boxes="[null, [100, 50, 500, 400], null]")
    assert response.status_code == 200, response.text
    answer = response.json()
    assert answer["request_id"] == response.headers["x-request-id"]
    assert answer["model"]["preset"] == "tiny"
    assert answer["model"]["version"].startswith("sha256:")
    assert answer["camera_convention"] == CAMERA_CONVENTION
    assert set(answer["timing"]) == {"queue_seconds", "preprocess_seconds", "inference_seconds", "total_seconds"}
    assert answer["timing"]["total_seconds"] >= answer["timing"]["inference_seconds"] > 0
    assert [image["index"] for image in answer["images"]] == [0, 1, 2]
    reference = answer["images"][0]["hypotheses"]
    assert reference == [
        {
            "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0],
            "translation": [0.0, 0.0, 1.0],
            "probability": 1.0,
            "discriminator_probability": 1.0,
        }
    ]
    for image in answer["images"][1:]:
        probabilities = [h["probability"] for h in image["hypotheses"]]
        assert len(probabilities) == 3
        assert probabilities == sorted(probabilities, reverse=True)
        assert all(0 <= p <= 1 for p in probabilities)
        rotation = np.array(image["hypotheses"][0]["rotation"])
        assert np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-4)


def test_rest_and_grpc_give_the_same_poses(server, photos):
    names = ["chelsea.jpg", "coffee.jpg", "astronaut.jpg", "right.webp"]
    boxes = [None, [50, 40, 550, 380], None, [100, 100, 600, 450]]
    rest = post_poses(server.url, [(n, photos[n]) for n in names], top_k=4, boxes=str(boxes).replace("None", "null"))
    assert rest.status_code == 200, rest.text
    channel, stub = grpc_stub(server.grpc_target)
    with channel:
        answer, call = stub.EstimatePoses.with_call(
            grpc_request([photos[n] for n in names], boxes, top_k=4),
            metadata=[("x-request-id", "parity-1")],
            timeout=30,
        )
    assert answer.request_id == "parity-1"
    assert ("x-request-id", "parity-1") in tuple((m.key, m.value) for m in call.trailing_metadata())
    assert answer.model.preset == "tiny"
    assert answer.model.camera_convention == CAMERA_CONVENTION
    for from_rest, from_grpc in zip(rest_poses(rest.json()), grpc_poses(answer), strict=True):
        assert from_rest.shape == from_grpc.shape
        assert np.allclose(from_rest, from_grpc, atol=1e-5)


def _rest_modes(image: dict) -> np.ndarray:
    """(K, 19): rotation (9), quaternion (4), translation (3), probability, spread, size of each mode."""
    rows = [
        [
            *np.ravel(m["rotation"]),
            *m["quaternion_xyzw"],
            *m["translation"],
            m["probability"],
            m["spread_deg"],
            m["size"],
        ]
        for m in image["modes"]
    ]
    return np.array(rows, dtype=np.float64)


def _grpc_modes(image) -> np.ndarray:
    rows = [[*m.rotation, *m.quaternion_xyzw, *m.translation, m.probability, m.spread_deg, m.size] for m in image.modes]
    return np.array(rows, dtype=np.float64)


def _check_modes_over_rest_and_grpc(server, images: list[tuple[str, bytes]]) -> dict:
    """One set over REST and gRPC: the same modes, masses, flags and confidence, each well formed. The REST body."""
    rest = post_poses(server.url, images, top_k=2)
    assert rest.status_code == 200, rest.text
    body = rest.json()
    channel, stub = grpc_stub(server.grpc_target)
    with channel:
        answer = stub.EstimatePoses(grpc_request([data for _, data in images], top_k=2), timeout=30)
    reference = body["images"][0]
    assert reference["modes"] == [
        {
            "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0],
            "translation": [0.0, 0.0, 1.0],
            "probability": 1.0,
            "spread_deg": 0.0,
            "size": 1,
        }
    ]
    assert reference["mass_within_15deg"] == 1.0
    assert reference["symmetric"] is False
    for from_rest, from_grpc in zip(body["images"], answer.images, strict=True):
        rest_modes, grpc_modes = _rest_modes(from_rest), _grpc_modes(from_grpc)
        assert rest_modes.shape == grpc_modes.shape
        assert 1 <= len(rest_modes) <= 8
        assert np.allclose(rest_modes, grpc_modes, atol=1e-5)
        probabilities = rest_modes[:, 16]
        assert probabilities.sum() <= 1 + 1e-6
        assert (np.diff(probabilities) <= 0).all()  # most probable first
        assert (rest_modes[:, 17] >= 0).all()
        assert (rest_modes[:, 18] >= 1).all()
        assert 0 <= from_rest["mass_within_15deg"] <= 1
        assert from_rest["mass_within_15deg"] >= from_rest["hypotheses"][0]["probability"] - 1e-6
        assert from_grpc.mass_within_15deg == pytest.approx(from_rest["mass_within_15deg"], abs=1e-6)
        assert from_grpc.symmetric == from_rest["symmetric"]
    masses = [image["mass_within_15deg"] for image in body["images"][1:]]
    assert body["confidence"] == pytest.approx(min(masses), abs=1e-7)
    assert answer.confidence == pytest.approx(body["confidence"], abs=1e-6)
    return body


def test_rest_and_grpc_give_the_same_modes_and_confidence(server, photos):
    names = ["coffee.jpg", "chelsea.jpg", "left.png", "right.webp"]
    _check_modes_over_rest_and_grpc(server, [(n, photos[n]) for n in names])


@pytest.fixture(scope="module")
def rendered_objects(tmp_path_factory) -> dict[str, list[tuple[str, bytes]]]:
    """Real renders (data v2's renderer) of a symmetric object, the bowl (continuous about its axis), and an
    asymmetric one, the duck: each object's frames, keyed by its symmetry label's kind."""
    from model.cli import main
    from model.data.co3d_format import read_jgz

    root = tmp_path_factory.mktemp("objects")
    arguments = ["render", str(root), "--objects", "duck", "white_bowl", "--procedural", "0", "--frames", "4"]
    assert main([*arguments, "--size", "160", "--sequences-per-object", "1", "--workers", "1", "--no-progress"]) == 0
    found: dict[str, list[tuple[str, bytes]]] = {}
    for sequences_file in sorted(root.glob("*/sequence_annotations.jgz")):
        for record in read_jgz(sequences_file):
            frames = sorted((sequences_file.parent / record["sequence_name"] / "images").iterdir())
            found[record["symmetry"]["kind"]] = [(f.name, f.read_bytes()) for f in frames]
    return found


def test_modes_come_back_for_a_symmetric_and_an_asymmetric_object(server, rendered_objects):
    assert set(rendered_objects) == {"none", "continuous"}  # the duck, then the bowl
    for kind, images in rendered_objects.items():
        assert len(images) == 4, kind
        body = _check_modes_over_rest_and_grpc(server, images)
        assert len(body["images"]) == 4
        assert all(isinstance(image["symmetric"], bool) for image in body["images"])


def _beside_the_server(server, checkpoint, photos, top_k: int) -> tuple[dict, dict, dict]:
    """The same three photos answered by a second server on `checkpoint` and by `server`, and the second's
    probabilities as GET /v1/model describes them."""
    running = ServerThread(settings_for(checkpoint, max_queue_delay_ms=0)).start()
    try:
        images = [(n, photos[n]) for n in ("astronaut.jpg", "coffee.jpg", "left.png")]
        other = post_poses(running.url, images, top_k=top_k).json()
        plain = post_poses(server.url, images, top_k=top_k).json()
        described = httpx.get(running.url + "/v1/model", timeout=10).json()["probabilities"]
    finally:
        running.stop()
    return other, plain, described


def test_the_server_applies_the_checkpoints_temperature(server, tiny_checkpoint, photos, tmp_path):
    calibrated = write_calibrated(tiny_checkpoint, tmp_path / "tiny-t4.safetensors", 4.0, {"test": "end to end"})
    tempered, raw, described = _beside_the_server(server, calibrated, photos, top_k=5)
    assert described["temperature"] == 4.0
    assert described["calibrated"] is True
    assert httpx.get(server.url + "/v1/model", timeout=10).json()["probabilities"]["calibrated"] is False
    for a, t in zip(raw["images"][1:], tempered["images"][1:], strict=True):
        pa = np.array([h["probability"] for h in a["hypotheses"]])
        pt = np.array([h["probability"] for h in t["hypotheses"]])
        assert np.allclose([h["rotation"] for h in a["hypotheses"]], [h["rotation"] for h in t["hypotheses"]])
        # The same ranking, each log-ratio to the top divided by T = 4.
        assert np.allclose(np.log(pt / pt[0]), np.log(pa / pa[0]) / 4.0, atol=1e-4)
        assert t["modes"][0]["probability"] != pytest.approx(a["modes"][0]["probability"], abs=1e-6)


def test_photos_sent_without_boxes_get_the_photos_temperature(server, tiny_checkpoint, photos, tmp_path):
    calibrated = write_calibrated(tiny_checkpoint, tmp_path / "tiny-t4.safetensors", 4.0, {"test": "end to end"})
    write_photos_temperature(calibrated, 8.0, {"test": "photos sent alone"})
    images = [(n, photos[n]) for n in ("astronaut.jpg", "coffee.jpg", "left.png")]
    running = ServerThread(settings_for(calibrated, max_queue_delay_ms=0)).start()
    try:
        described = httpx.get(running.url + "/v1/model", timeout=10).json()["probabilities"]
        alone = post_poses(running.url, images, top_k=5).json()
        boxes = json.dumps([image["box"] for image in alone["images"]])
        boxed = post_poses(running.url, images, top_k=5, boxes=boxes).json()
    finally:
        running.stop()
    raw_alone = post_poses(server.url, images, top_k=5).json()
    raw_boxed = post_poses(server.url, images, top_k=5, boxes=boxes).json()
    assert (described["temperature"], described["photos_temperature"]) == (4.0, 8.0)
    assert {image["box_source"] for image in alone["images"]} != {"client"}
    assert {image["box_source"] for image in boxed["images"]} == {"client"}
    for answer, raw, temperature in ((alone, raw_alone, 8.0), (boxed, raw_boxed, 4.0)):
        for a, t in zip(raw["images"][1:], answer["images"][1:], strict=True):
            pa = np.array([h["probability"] for h in a["hypotheses"]])
            pt = np.array([h["probability"] for h in t["hypotheses"]])
            assert np.allclose(np.log(pt / pt[0]), np.log(pa / pa[0]) / temperature, atol=1e-4)


def test_the_server_ranks_by_the_checkpoints_stored_mm_ranking(server, tiny_checkpoint, photos, tmp_path):
    stored = write_ranking(tiny_checkpoint, tmp_path / "tiny-mm.safetensors", RankingChoice("mm", 6))
    answer, plain, described = _beside_the_server(server, stored, photos, top_k=10)
    assert (described["ranking"], described["candidates"]) == ("mm", 6)
    assert httpx.get(server.url + "/v1/model", timeout=10).json()["probabilities"]["ranking"] == "discriminator"
    for mm, discriminator in zip(answer["images"][1:], plain["images"][1:], strict=True):
        probabilities = [h["discriminator_probability"] for h in mm["hypotheses"]]
        # MM orders the discriminator's 6 most probable first, then the rest by the discriminator: the same 10
        # hypotheses with the same discriminator probabilities as the discriminator's own answer, in another order,
        # each listed with its share of MM's density (test_ranked_order.py).
        assert min(probabilities[:6]) >= max(probabilities[6:])
        assert sorted(probabilities, reverse=True) == pytest.approx(
            [h["probability"] for h in discriminator["hypotheses"]]
        )
        assert [h["probability"] for h in discriminator["hypotheses"]] == pytest.approx(
            [h["discriminator_probability"] for h in discriminator["hypotheses"]]
        )


async def _burst(server, photos, count: int):
    """`count` concurrent requests, alternating REST and gRPC, each with its own images and top_k."""
    names = list(photos)
    sets = [[names[i % 5], names[(i + 1) % 5], names[(i + 3) % 5]][: 2 + i % 2] for i in range(count)]
    async with (
        httpx.AsyncClient(base_url=server.url, timeout=60) as client,
        grpc.aio.insecure_channel(server.grpc_target) as channel,
    ):
        stub = pb_grpc.PoseServiceStub(channel)

        async def one(i: int):
            images = [photos[n] for n in sets[i]]
            if i % 2:
                answer = await stub.EstimatePoses(grpc_request(images, top_k=1 + i % 4), timeout=60)
                return grpc_poses(answer)
            files = [("images", (n, photos[n])) for n in sets[i]]
            response = await client.post("/v1/poses", files=files, data={"top_k": str(1 + i % 4)})
            assert response.status_code == 200, response.text
            return rest_poses(response.json())

        together = await asyncio.gather(*(one(i) for i in range(count)))
        alone = [await one(i) for i in range(count)]
    return together, alone


def test_concurrent_requests_are_batched_and_each_equals_its_answer_alone(server, photos):
    before = server.metrics()
    together, alone = asyncio.run(_burst(server, photos, 16))
    for batched, single in zip(together, alone, strict=True):
        for a, b in zip(batched, single, strict=True):
            assert a.shape == b.shape
            assert np.allclose(a, b, atol=1e-5)
    after = server.metrics()
    batches = after["aden_batch_requests"][("aden_batch_requests_count", ())] - before["aden_batch_requests"].get(
        ("aden_batch_requests_count", ()), 0
    )
    requests = after["aden_batch_requests"][("aden_batch_requests_sum", ())] - before["aden_batch_requests"].get(
        ("aden_batch_requests_sum", ()), 0
    )
    assert requests == 32
    # The 16 sent alone took 16 batches; the 16 sent together took fewer than 16.
    assert batches < 32, f"{requests} requests took {batches} batches: nothing was batched"


def test_metrics_parse_and_hold_every_family(server, photos):
    assert post_poses(server.url, [("a", photos["chelsea.jpg"]), ("b", photos["coffee.jpg"])]).status_code == 200
    families = server.metrics()
    for name in FAMILIES:
        parsed = name.removesuffix("_total")  # the parser names counters without their suffix
        assert parsed in families, f"{name} missing from /metrics"
    assert families["aden_requests"][("aden_requests_total", (("code", "200"), ("transport", "rest")))] >= 1
    assert ("aden_request_duration_seconds_bucket", (("le", "+Inf"), ("transport", "rest"))) in families[
        "aden_request_duration_seconds"
    ]
    assert families["aden_images"][("aden_images_total", ())] >= 2


def test_each_request_logs_one_json_line_with_its_id_and_timing(server, photos, caplog):
    caplog.set_level(logging.INFO, logger="aden.access")
    headers = {"X-Request-ID": "log-check-42"}
    response = post_poses(server.url, [("a", photos["chelsea.jpg"]), ("b", photos["coffee.jpg"])], headers=headers)
    assert response.headers["x-request-id"] == "log-check-42"
    post_poses(server.url, [("a", photos["chelsea.jpg"])], headers={"X-Request-ID": "log-check-43"})
    lines = {r.fields["request_id"]: r.fields for r in caplog.records if r.name == "aden.access"}
    ok, bad = lines["log-check-42"], lines["log-check-43"]
    assert ok["code"] == "200"
    assert ok["transport"] == "rest"
    assert {"queue_s", "preprocess_s", "inference_s", "total_s", "batch_requests"} <= set(ok)
    assert bad["code"] == "422"
    assert "2-10 images" in bad["error"]
    from service.logs import JsonFormatter

    record = next(r for r in caplog.records if getattr(r, "fields", {}).get("request_id") == "log-check-42")
    import json

    assert json.loads(JsonFormatter().format(record))["request_id"] == "log-check-42"


def test_operations_endpoints(server):
    assert httpx.get(server.url + "/healthz").json() == {"status": "alive"}
    assert httpx.get(server.url + "/readyz").status_code == 200
    model = httpx.get(server.url + "/v1/model").json()
    assert model["preset"] == "tiny"
    assert model["num_hypotheses"] == 64
    assert model["input_size"] == 32
    assert model["limits"]["min_images"] == 2
    assert model["limits"]["max_images"] == 10
    assert model["camera_convention"] == CAMERA_CONVENTION
    assert model["quaternion_order"] == "xyzw"
    docs = httpx.get(server.url + "/docs")
    assert docs.status_code == 200
    assert "swagger" in docs.text.lower()
    schema = httpx.get(server.url + "/openapi.json").json()
    assert "multipart/form-data" in schema["paths"]["/v1/poses"]["post"]["requestBody"]["content"]


def test_grpc_health_and_reflection(server):
    with grpc.insecure_channel(server.grpc_target) as channel:
        health = health_pb2_grpc.HealthStub(channel)
        for service in ("", "pose.v1.PoseService"):
            status = health.Check(health_pb2.HealthCheckRequest(service=service), timeout=10).status
            assert status == health_pb2.HealthCheckResponse.SERVING
        stub = reflection_pb2_grpc.ServerReflectionStub(channel)
        replies = stub.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]))
        names = {s.name for reply in replies for s in reply.list_services_response.service}
    assert {"pose.v1.PoseService", "grpc.health.v1.Health"} <= names


def test_a_lone_request_skips_the_window_unless_it_is_fixed(tiny_checkpoint, photos):
    # batch_window=incoming (the default): nothing else is being decoded, so the request is computed at once;
    # batch_window=fixed: it waits the whole window (Triton's rule). /v1/model says which.
    from tests.service.conftest import ServerThread, settings_for

    images = [("a.jpg", photos["chelsea.jpg"]), ("b.jpg", photos["coffee.jpg"])]
    waited = {}
    for window in ("incoming", "fixed"):
        running = ServerThread(settings_for(tiny_checkpoint, max_queue_delay_ms=1500, batch_window=window)).start()
        try:
            assert httpx.get(running.url + "/v1/model").json()["batching"]["batch_window"] == window
            response = post_poses(running.url, images)
            assert response.status_code == 200, response.text
            waited[window] = response.json()["timing"]["queue_seconds"]
        finally:
            running.stop()
    assert waited["incoming"] < 0.5
    assert waited["fixed"] >= 1.4

"""The `geometry` switch (issue 18) through a real server on loopback serving the shipped model: REST and gRPC,
the client and `aden estimate`, errors, and the geometry histogram in a real /metrics scrape.

The shipped model was not trained on these photos: a near-identity answer for the rectified stereo pair comes
from the photos' matches, and photos that share nothing leave the model's answer exactly as it was.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import httpx
import numpy as np
import pytest
from skimage import data as skdata

from model.checkpoint import SHIPPED_CHECKPOINT
from model.cli import main
from service.client import GrpcClient, RestClient
from service.client.inputs import build_request
from service.client.rest import _multipart
from tests.service.conftest import ServerThread, encode, grpc_request, grpc_stub, post_poses, settings_for

pytest.importorskip("cv2", reason="geometry needs OpenCV (`pip install -e .[serve]`)")

HISTOGRAM = "aden_geometry_duration_seconds"


def _angle_deg(rotation) -> float:
    r = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    return math.degrees(math.acos(np.clip((np.trace(r) - 1) / 2, -1, 1)))


@pytest.fixture(scope="module")
def stereo() -> list[tuple[str, bytes]]:
    left, right, _ = skdata.stereo_motorcycle()
    return [("left.jpg", encode(left, "JPEG", quality=90)), ("right.jpg", encode(right, "JPEG", quality=90))]


@pytest.fixture(scope="module")
def noise() -> list[tuple[str, bytes]]:
    rng = np.random.default_rng(5)
    return [(f"noise{i}.jpg", encode(rng.integers(0, 256, (300, 400, 3), dtype=np.uint8), "JPEG")) for i in (0, 1)]


@pytest.fixture(scope="module")
def shipped():
    # The centred crop, as before the box finder: these tests check the switch through every interface. Cropped at
    # the box the finder finds, the shipped model is sure of a wrong answer for this pair and its veto keeps the
    # matches out (geometry_inliers 9 against > 50): the fusion by evidence of issue 45 is what that needs.
    settings = settings_for(SHIPPED_CHECKPOINT, max_queue_delay_ms=5, find_boxes=False)
    running = ServerThread(settings).start()
    yield running
    running.stop()


def _geometry_count(server) -> float:
    return server.sample(HISTOGRAM, f"{HISTOGRAM}_count")


def test_rest_geometry_on_a_stereo_pair_finds_its_parallel_cameras(shipped, stereo):
    before = _geometry_count(shipped)
    plain = post_poses(shipped.url, stereo, top_k=3)
    assert plain.status_code == 200, plain.text
    assert _geometry_count(shipped) == before  # geometry off: nothing matched
    assert [image["geometry_inliers"] for image in plain.json()["images"]] == [None, None]
    response = post_poses(shipped.url, stereo, top_k=3, geometry="on")
    assert response.status_code == 200, response.text
    first, second = response.json()["images"]
    assert first["geometry_inliers"] is None  # the reference
    assert second["geometry_inliers"] > 50
    assert _angle_deg(second["hypotheses"][0]["rotation"]) < 5.0  # a rectified pair: the cameras are parallel
    # The model alone does not say so: the answer above is the matches' doing.
    assert _angle_deg(plain.json()["images"][1]["hypotheses"][0]["rotation"]) > 5.0
    # (f) the histogram in a real scrape: one observation for this one request with geometry on.
    assert _geometry_count(shipped) == before + 1
    assert shipped.sample(HISTOGRAM, f"{HISTOGRAM}_sum") > 0


def test_photos_that_share_nothing_are_answered_as_without_geometry(shipped, noise):
    off = post_poses(shipped.url, noise, top_k=5, geometry="off")
    on = post_poses(shipped.url, noise, top_k=5, geometry="on")
    assert off.status_code == on.status_code == 200, (off.text, on.text)
    for a, b in zip(off.json()["images"], on.json()["images"], strict=True):
        assert [h["rotation"] for h in a["hypotheses"]] == [h["rotation"] for h in b["hypotheses"]]
        assert [h["quaternion_xyzw"] for h in a["hypotheses"]] == [h["quaternion_xyzw"] for h in b["hypotheses"]]
        assert np.allclose(
            [h["probability"] for h in a["hypotheses"]], [h["probability"] for h in b["hypotheses"]], atol=1e-6, rtol=0
        )
    assert [image["geometry_inliers"] for image in on.json()["images"]] == [None, 0]


@pytest.mark.parametrize("value", ["bogus", "true", "1"])
def test_a_bad_geometry_value_is_refused_and_the_server_keeps_serving(shipped, stereo, value):
    response = post_poses(shipped.url, stereo, geometry=value)
    assert response.status_code == 422, response.text
    error = response.json()["error"]
    assert error["code"] == "invalid_argument"
    assert "'off' or 'on'" in error["message"]
    assert repr(value) in error["message"]
    assert post_poses(shipped.url, stereo, top_k=1).status_code == 200


def test_grpc_geometry_on_a_stereo_pair(shipped, stereo):
    channel, stub = grpc_stub(shipped.grpc_target)
    images = [data for _, data in stereo]
    with channel:
        on = grpc_request(images, top_k=2)
        on.geometry = True
        answer = stub.EstimatePoses(on, timeout=60)
        plain = stub.EstimatePoses(grpc_request(images, top_k=2), timeout=60)
    first, second = answer.images
    assert not first.HasField("geometry_inliers")
    assert second.HasField("geometry_inliers")
    assert second.geometry_inliers > 50
    assert _angle_deg(second.hypotheses[0].rotation) < 5.0
    assert not any(image.HasField("geometry_inliers") for image in plain.images)  # off: absent, as before


def test_the_client_and_the_cli_pass_the_switch(shipped, stereo, tmp_path, capsys):
    images = [data for _, data in stereo]
    with RestClient(shipped.url) as rest, GrpcClient(shipped.grpc_target) as grpc_client:
        for client in (rest, grpc_client):
            estimate = client.estimate(images, top_k=2, geometry=True)
            assert estimate.images[0].geometry_inliers is None
            assert estimate.images[1].geometry_inliers > 50
            assert estimate.images[1].best.angle_deg < 5.0
        assert rest.estimate(images, top_k=1).images[1].geometry_inliers is None
    paths = []
    for name, data in stereo:
        (tmp_path / name).write_bytes(data)
        paths.append(str(tmp_path / name))
    assert main(["estimate", *paths, "--url", shipped.url, "--geometry", "--json", "--top-k", "1"]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert [image["geometry_inliers"] for image in answer["images"]][0] is None
    assert answer["images"][1]["geometry_inliers"] > 50
    argv = ["estimate", *paths, "--grpc", "--target", shipped.grpc_target, "--geometry", "--top-k", "1"]
    assert main(argv) == 0
    table = capsys.readouterr().out
    assert "inliers" in table.splitlines()[3]
    row = next(line for line in table.splitlines() if line.startswith("1: "))
    assert int(row.split()[-1]) > 50  # image 1's row ends with its inlier count
    assert main(["estimate", *paths, "--url", shipped.url, "--top-k", "1"]) == 0
    assert "inliers" not in capsys.readouterr().out


def test_the_client_sends_the_field_only_when_geometry_is_on():
    photos = [b"\xff\xd8\xff one", b"\xff\xd8\xff two"]
    assert "geometry" not in _multipart(build_request(photos))[1]  # a server from before the switch still answers
    assert _multipart(build_request(photos, geometry=True))[1]["geometry"] == "on"
    with pytest.raises(Exception, match="geometry must be True or False"):
        build_request(photos, geometry="on")


def test_docs_and_model_describe_the_switch(shipped):
    schema = httpx.get(shipped.url + "/openapi.json", timeout=10).json()
    form = schema["paths"]["/v1/poses"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]
    field = form["properties"]["geometry"]
    assert field["enum"] == ["off", "on"]
    assert field["default"] == "off"
    assert "latency" in field["description"]
    image = schema["components"]["schemas"]["ImageResult"]["properties"]["geometry_inliers"]
    assert "inlier matches" in image["description"]
    described = httpx.get(shipped.url + "/v1/model", timeout=10).json()["geometry"]
    assert described["available"] is True
    assert described["values"] == ["off", "on"]

    from model.two_view.settings import SESSION_FEATURE_MAX_SIDE, SESSION_MAX_FEATURES  # the evaluation's too

    served = (SESSION_FEATURE_MAX_SIDE, SESSION_MAX_FEATURES)
    assert (described["feature_max_side"], described["max_features"]) == served
    from model.two_view.settings import GeometrySettings  # the served guidance is the settings' defaults

    defaults = GeometrySettings()
    assert (described["weight"], described["min_model_mass"]) == (defaults.weight, defaults.min_model_mass)
    assert (described["model_radius_deg"], described["min_model_ratio"]) == (
        defaults.model_radius_deg,
        defaults.min_model_ratio,
    )


def test_a_deadline_passed_while_matching_is_a_504_and_nothing_is_computed(shipped, stereo):
    response = post_poses(shipped.url, stereo, geometry="on", headers={"X-Request-Timeout-Ms": "40"})
    assert response.status_code == 504, response.text  # SIFT on the two photos alone takes longer than 40 ms
    assert "deadline passed" in response.json()["error"]["message"]
    assert post_poses(shipped.url, stereo, geometry="on").status_code == 200


def test_a_server_without_opencv_refuses_geometry_and_serves_the_rest(shipped, stereo, monkeypatch):
    monkeypatch.setattr(shipped.engine, "geometry_available", False)
    response = post_poses(shipped.url, stereo, geometry="on")
    assert response.status_code == 422
    assert "OpenCV is not installed" in response.json()["error"]["message"]
    assert post_poses(shipped.url, stereo).status_code == 200


def test_the_service_and_the_client_import_without_opencv():
    code = (
        "import sys; sys.modules['cv2'] = None\n"  # `import cv2` now raises ImportError
        "import model.inference, service.server, service.client.cli, service.client.export\n"
        "assert 'model.two_view.epipolar' not in sys.modules\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr

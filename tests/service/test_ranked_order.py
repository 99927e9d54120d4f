"""One ranking, one probability (issue 46): on every interface a photo's hypotheses descend by the `probability`
they carry, and the first is the answer, on a server ranked as the shipped model is (MM at the discriminator's top
candidates, with a temperature), where that order is not the discriminator's.

The page's check is in test_page.py (it needs the browser). Every test is one request, or a session in lock step.
"""

from __future__ import annotations

import json
import queue

import numpy as np
import pytest
from skimage import data as skdata

from model.cli import main
from service.client import GrpcClient, RestClient
from service.client.results import from_json, from_proto
from service.grpc_stubs import pose_service_pb2 as pb
from tests.service.conftest import MM_CANDIDATES, encode, grpc_request, grpc_stub, post_poses, rest_poses

TOP_K = 10  # past the MM_CANDIDATES scored hypotheses, so a list holds unscored ones too
NAMES = ("astronaut.jpg", "coffee.jpg", "left.png")


def assert_ranked(probabilities, discriminator) -> None:
    """A photo's list, as any interface gives it: descending by probability, MM's shares over its candidates (the
    discriminator's most probable) first, then the unscored at 0 in the discriminator's order."""
    p, d = np.asarray(probabilities), np.asarray(discriminator)
    assert len(p) == TOP_K
    assert np.all(np.diff(p) <= 0), p
    assert p[0] == p.max()
    assert p[:MM_CANDIDATES].sum() == pytest.approx(1.0, abs=1e-5)
    assert np.all(p[MM_CANDIDATES:] == 0)
    assert ((d >= 0) & (d <= 1)).all()
    assert d[:MM_CANDIDATES].min() >= d[MM_CANDIDATES:].max()
    assert np.all(np.diff(d[MM_CANDIDATES:]) <= 0)


@pytest.fixture(scope="module")
def rest_answer(mm_server, photos) -> dict:
    response = post_poses(mm_server.url, [(n, photos[n]) for n in NAMES], top_k=TOP_K)
    assert response.status_code == 200, response.text
    return response.json()


def _rest_lists(answer: dict) -> list[tuple[list[float], list[float]]]:
    return [
        ([h["probability"] for h in image["hypotheses"]], [h["discriminator_probability"] for h in image["hypotheses"]])
        for image in answer["images"][1:]
    ]


def test_rest_lists_descend_by_probability_and_the_first_is_the_answer(mm_server, rest_answer, photos):
    reference = rest_answer["images"][0]["hypotheses"]
    assert [(h["probability"], h["discriminator_probability"]) for h in reference] == [(1.0, 1.0)]
    for probabilities, discriminator in _rest_lists(rest_answer):
        assert_ranked(probabilities, discriminator)
    # MM's order, not the discriminator's: some photo's list does not descend by the discriminator's probability.
    assert any(np.any(np.diff(d) > 0) for _, d in _rest_lists(rest_answer))
    # top_k takes the first k of that order.
    fewer = post_poses(mm_server.url, [(n, photos[n]) for n in NAMES], top_k=3).json()
    for short, full in zip(rest_poses(fewer)[1:], rest_poses(rest_answer)[1:], strict=True):
        assert np.allclose(short, full[:3], atol=1e-6)
    # The belief backing the answer is the discriminator's mass near the first: at least its own.
    for image in rest_answer["images"][1:]:
        assert image["mass_within_15deg"] >= image["hypotheses"][0]["discriminator_probability"] - 1e-6


def test_grpc_gives_the_rest_order_and_probabilities(mm_server, rest_answer, photos):
    channel, stub = grpc_stub(mm_server.grpc_target)
    with channel:
        answer = stub.EstimatePoses(grpc_request([photos[n] for n in NAMES], top_k=TOP_K), timeout=60)
    for image, expected in zip(answer.images[1:], rest_answer["images"][1:], strict=True):
        assert all(h.HasField("discriminator_probability") for h in image.hypotheses)
        probabilities = [h.probability for h in image.hypotheses]
        discriminator = [h.discriminator_probability for h in image.hypotheses]
        assert_ranked(probabilities, discriminator)
        assert probabilities == pytest.approx([h["probability"] for h in expected["hypotheses"]], abs=1e-6)
        assert discriminator == pytest.approx([h["discriminator_probability"] for h in expected["hypotheses"]])
        rotations = [list(h.rotation) for h in image.hypotheses]
        assert np.allclose(rotations, [np.ravel(h["rotation"]) for h in expected["hypotheses"]], atol=1e-6)


@pytest.mark.parametrize("client_class", [RestClient, GrpcClient])
def test_the_client_lists_descend_and_its_best_is_the_first(mm_server, rest_answer, photos, client_class):
    target = mm_server.url if client_class is RestClient else mm_server.grpc_target
    with client_class(target) as client:
        estimate = client.estimate([photos[n] for n in NAMES], top_k=TOP_K)
    for image, expected in zip(estimate.images[1:], rest_answer["images"][1:], strict=True):
        assert_ranked(
            [h.probability for h in image.hypotheses], [h.discriminator_probability for h in image.hypotheses]
        )
        assert image.best is image.hypotheses[0]
        assert np.allclose(image.best.rotation, expected["hypotheses"][0]["rotation"], atol=1e-6)
        assert image.best.to_dict()["discriminator_probability"] == image.best.discriminator_probability


def test_the_command_line_prints_the_rest_order(mm_server, rest_answer, photos, tmp_path, capsys):
    paths = []
    for name in NAMES:
        (tmp_path / name).write_bytes(photos[name])
        paths.append(str(tmp_path / name))
    assert main(["estimate", *paths, "--url", mm_server.url, "--top-k", str(TOP_K), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert np.allclose(_rest_lists(printed), _rest_lists(rest_answer), atol=1e-6)
    assert main(["estimate", *paths, "--grpc", "--target", mm_server.grpc_target, "--top-k", str(TOP_K)]) == 0
    lines = capsys.readouterr().out.splitlines()
    # Each hypothesis row after the 24-character name column: rank, prob, disc, angle, ...
    rows = [line[24:].split() for line in lines if line[24:].split()[:1] and line[24:].split()[0].isdigit()]
    assert len(rows) == 1 + 2 * TOP_K
    for k, (probabilities, discriminator) in enumerate(_rest_lists(rest_answer)):
        printed_rows = rows[1 + k * TOP_K : 1 + (k + 1) * TOP_K]
        assert [int(row[0]) for row in printed_rows] == list(range(1, TOP_K + 1))
        assert [float(row[1]) for row in printed_rows] == pytest.approx(probabilities, abs=6e-5)
        assert [float(row[2]) for row in printed_rows] == pytest.approx(discriminator, abs=6e-5)


class _Session:
    """A StreamPoses session in lock step: each frame, then its answer."""

    def __init__(self, stub) -> None:
        self._messages: queue.Queue = queue.Queue()
        self._call = stub.StreamPoses(iter(self._messages.get, None), timeout=600)

    def send(self, data: bytes, **fields) -> pb.StreamPosesResponse:
        self._messages.put(pb.StreamPosesRequest(image=pb.InputImage(data=data), **fields))
        return next(self._call)

    def close(self) -> None:
        self._messages.put(None)
        list(self._call)


@pytest.mark.parametrize("geometry", [False, True])
def test_stream_poses_lists_descend_by_probability(mm_server, photos, geometry):
    if geometry:
        pytest.importorskip("cv2", reason="geometry needs OpenCV (`pip install -e .[serve]`)")
        # Overlapping views of one photo, so the matches reach every frame.
        photo = skdata.astronaut()
        frames = [encode(photo[100:340, 40 + 12 * i : 360 + 12 * i], "JPEG", quality=90) for i in range(3)]
    else:
        frames = [photos[n] for n in NAMES]
    channel, stub = grpc_stub(mm_server.grpc_target)
    with channel:
        session = _Session(stub)
        for i, frame in enumerate(frames):
            answer = session.send(frame, top_k=TOP_K, geometry=geometry) if i == 0 else session.send(frame)
            assert answer.status == pb.FRAME_STATUS_ADDED, answer.status_message
        session.close()
        unary = stub.EstimatePoses(grpc_request([frames[0], frames[2]], top_k=TOP_K), timeout=60)
    last = answer.poses.images[2]
    probabilities = [h.probability for h in last.hypotheses]
    discriminator = [h.discriminator_probability for h in last.hypotheses]
    for image in answer.poses.images[1:]:
        listed = [h.probability for h in image.hypotheses]
        assert np.all(np.diff(listed) <= 0), listed
    if not geometry:  # the model's answer for [frame 0, frame 2], as EstimatePoses lists it
        assert_ranked(probabilities, discriminator)
        assert probabilities == pytest.approx([h.probability for h in unary.images[1].hypotheses], abs=1e-6)
    else:  # reached: the averaged rotation joined to the discriminator's belief, which orders the list
        assert all(image.geometry_reached for image in answer.poses.images)
        assert probabilities == pytest.approx(discriminator, abs=1e-6)


def test_an_answer_from_a_server_before_the_field_parses_without_it():
    identity = {"rotation": np.eye(3).tolist(), "quaternion_xyzw": [0, 0, 0, 1], "translation": [0, 0, 1]}
    old = {
        "request_id": "r",
        "images": [{"index": 0, "hypotheses": [{**identity, "probability": 1.0}]}],
        "model": {"name": "aden", "version": "v", "preset": "tiny"},
        "timing": {"queue_seconds": 0, "preprocess_seconds": 0, "inference_seconds": 0, "total_seconds": 0},
    }
    assert from_json(old).images[0].best.discriminator_probability is None
    pose = {"rotation": np.eye(3).ravel().tolist(), "quaternion_xyzw": [0, 0, 0, 1], "translation": [0, 0, 1]}
    reference = pb.ImagePoses(hypotheses=[pb.Hypothesis(**pose, probability=1.0)])
    assert from_proto(pb.EstimatePosesResponse(images=[reference])).images[0].best.discriminator_probability is None

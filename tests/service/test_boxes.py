"""The box each answer carries (issue 43): the client's when sent, else the server's box finder's, over REST, gRPC
and the Python client, against real servers on loopback; and the finder's boxes on real renders with masks."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from model.box_finder.locate import box_iou
from model.data.co3d import mask_to_bbox
from model.preprocess import centre_square_box
from service.client import GrpcClient, RestClient
from service.grpc_stubs import pose_service_pb2 as pb
from tests.service.conftest import ServerThread, grpc_request, grpc_stub, post_poses, settings_for

NAMES = ["chelsea.jpg", "coffee.jpg", "left.png"]
BOXES = [None, [50, 40, 550, 380], None]
_SOURCES = {pb.BOX_SOURCE_CLIENT: "client", pb.BOX_SOURCE_FOUND: "found", pb.BOX_SOURCE_CENTRE: "centre"}


def _sizes(photos) -> list[tuple[int, int]]:
    import io

    return [Image.open(io.BytesIO(photos[n])).size for n in NAMES]


def test_rest_grpc_and_the_client_answer_the_same_boxes(server, photos):
    rest = post_poses(server.url, [(n, photos[n]) for n in NAMES], top_k=1, boxes=json.dumps(BOXES))
    assert rest.status_code == 200, rest.text
    images = rest.json()["images"]
    assert images[1]["box_source"] == "client"
    assert images[1]["box"] == BOXES[1]
    for image, (width, height) in zip(images, _sizes(photos), strict=True):
        x0, y0, x1, y1 = image["box"]
        assert 0 <= x0 < x1 <= width
        assert 0 <= y0 < y1 <= height
    assert {images[0]["box_source"], images[2]["box_source"]} <= {"found", "centre"}
    channel, stub = grpc_stub(server.grpc_target)
    with channel:
        answer = stub.EstimatePoses(grpc_request([photos[n] for n in NAMES], BOXES, top_k=1), timeout=30)
    for from_rest, from_grpc in zip(images, answer.images, strict=True):
        assert _SOURCES[from_grpc.box_source] == from_rest["box_source"]
        grpc_box = [from_grpc.box.x0, from_grpc.box.y0, from_grpc.box.x1, from_grpc.box.y1]
        assert np.allclose(grpc_box, from_rest["box"], atol=1e-3)  # float32 on the wire
    files = [photos[n] for n in NAMES]
    with RestClient(server.url) as client:
        by_rest = client.estimate(files, boxes=BOXES, top_k=1)
    with GrpcClient(server.grpc_target) as client:
        by_grpc = client.estimate(files, boxes=BOXES, top_k=1)
    for estimate in (by_rest, by_grpc):
        assert [i.box_source for i in estimate.images] == [i["box_source"] for i in images]
        assert np.allclose([i.box for i in estimate.images], [i["box"] for i in images], atol=1e-3)
        assert estimate.to_dict()["images"][1]["box"] == pytest.approx(BOXES[1])


def test_without_the_finder_photos_are_cropped_at_their_centre(tiny_checkpoint, photos):
    running = ServerThread(settings_for(tiny_checkpoint, find_boxes=False)).start()
    try:
        described = running.engine.describe()
        assert described["box_finder"] is None
        body = post_poses(running.url, [(n, photos[n]) for n in NAMES], top_k=1).json()
    finally:
        running.stop()
    for image, (width, height) in zip(body["images"], _sizes(photos), strict=True):
        assert image["box_source"] == "centre"
        assert image["box"] == pytest.approx(list(centre_square_box(width, height)))


@pytest.fixture(scope="module")
def rendered_frames(tmp_path_factory) -> list[tuple[bytes, tuple[int, int, int, int]]]:
    """Frames of the duck rendered as data v2 renders it (224 px, the look scene), each with its mask's box."""
    from model.cli import main

    root = tmp_path_factory.mktemp("finder-render")
    arguments = ["render", str(root), "--objects", "duck", "--procedural", "0", "--frames", "6", "--size", "224"]
    assert main([*arguments, "--sequences-per-object", "1", "--workers", "1", "--no-progress", "--seed", "3"]) == 0
    frames = []
    for image in sorted(root.glob("*/*/images/*.jpg")):
        mask = np.asarray(Image.open(str(image).replace("images", "masks").replace(".jpg", ".png")).convert("L"))
        frames.append((image.read_bytes(), mask_to_bbox(mask / 255.0)))
    return frames


def test_the_shipped_finder_finds_a_rendered_object_near_its_mask_box(server, rendered_frames):
    assert server.engine.describe()["box_finder"]["runtime"] in ("onnxruntime", "torch")
    images = [(f"frame{i}.jpg", data) for i, (data, _) in enumerate(rendered_frames)]
    body = post_poses(server.url, images, top_k=1).json()
    ious = [box_iou(tuple(i["box"]), box) for i, (_, box) in zip(body["images"], rendered_frames, strict=True)]
    assert all(i["box_source"] == "found" for i in body["images"])
    # On val, 96 % of found boxes reach IoU 0.5 (docs/boxes.md): a frame of six may merge the object with a prop.
    assert sum(iou > 0.5 for iou in ious) >= len(ious) - 1, ious
    assert float(np.median(ious)) > 0.7, ious

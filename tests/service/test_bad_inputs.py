"""A table of bad requests, each with its status and an actionable message; the server keeps serving."""

from __future__ import annotations

import asyncio
import io

import grpc
import httpx
import numpy as np
import pytest
from PIL import Image

from service.multipart import read_form
from tests.service.conftest import grpc_request, grpc_stub, post_poses


def noise_png(side: int, seed: int = 0) -> bytes:
    pixels = np.random.default_rng(seed).integers(0, 256, (side, side, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG")
    return buffer.getvalue()


def black_png(width: int, height: int) -> bytes:
    buffer = io.BytesIO()
    Image.new("L", (width, height)).save(buffer, format="PNG")
    return buffer.getvalue()


def gif(photo: bytes) -> bytes:
    buffer = io.BytesIO()
    Image.open(io.BytesIO(photo)).save(buffer, format="GIF")
    return buffer.getvalue()


# (id, images (names from the photos fixture or bytes), form fields, headers, status, code, message fragment)
CASES = [
    ("one image", ["chelsea.jpg"], {}, {}, 422, "invalid_argument", "send 2-10 images"),
    ("eleven images", ["chelsea.jpg"] * 11, {}, {}, 422, "invalid_argument", "got 11"),
    ("no images", [], {"top_k": "3"}, {}, 422, "invalid_argument", "got 0"),
    ("text named .jpg", ["chelsea.jpg", b"hello, not an image"], {}, {}, 415, "unsupported_media_type", "not JPEG"),
    ("gif", ["chelsea.jpg", "gif"], {}, {}, 415, "unsupported_media_type", "read from the bytes"),
    ("truncated jpeg", ["chelsea.jpg", "truncated"], {}, {}, 422, "invalid_argument", "could not be decoded"),
    ("boxes not json", ["chelsea.jpg", "coffee.jpg"], {"boxes": "[1, 2"}, {}, 400, "bad_request", "not valid JSON"),
    ("boxes not a list", ["chelsea.jpg", "coffee.jpg"], {"boxes": '{"a": 1}'}, {}, 422, "invalid_argument", "list"),
    (
        "one box for two",
        ["chelsea.jpg", "coffee.jpg"],
        {"boxes": "[null]"},
        {},
        422,
        "invalid_argument",
        "1 boxes for 2",
    ),
    (
        "box outside",
        ["chelsea.jpg", "coffee.jpg"],
        {"boxes": "[null, [10, 10, 700, 300]]"},
        {},
        422,
        "invalid_argument",
        "outside the image (600 x 400",
    ),
    (
        "empty box",
        ["chelsea.jpg", "coffee.jpg"],
        {"boxes": "[[50, 50, 40, 90], null]"},
        {},
        422,
        "invalid_argument",
        "empty",
    ),
    (
        "three numbers",
        ["chelsea.jpg", "coffee.jpg"],
        {"boxes": "[[1, 2, 3], null]"},
        {},
        422,
        "invalid_argument",
        "4 numbers",
    ),
    ("top_k zero", ["chelsea.jpg", "coffee.jpg"], {"top_k": "0"}, {}, 422, "invalid_argument", "between 1 and M = 64"),
    ("top_k over M", ["chelsea.jpg", "coffee.jpg"], {"top_k": "65"}, {}, 422, "invalid_argument", "between 1 and M"),
    ("top_k text", ["chelsea.jpg", "coffee.jpg"], {"top_k": "five"}, {}, 422, "invalid_argument", "integer"),
    ("unknown field", ["chelsea.jpg", "coffee.jpg"], {"topk": "3"}, {}, 400, "bad_request", "unknown form fields"),
    ("image too large", ["chelsea.jpg", "noise"], {}, {}, 413, "payload_too_large", "over the limit of 1000000 bytes"),
    ("body too large", ["big"] * 4, {}, {}, 413, "payload_too_large", "request body"),
    ("too many pixels", ["chelsea.jpg", "bomb"], {}, {}, 413, "payload_too_large", "pixels, over the limit"),
    (
        "bad timeout",
        ["chelsea.jpg", "coffee.jpg"],
        {},
        {"X-Request-Timeout-Ms": "soon"},
        400,
        "bad_request",
        "milliseconds",
    ),
]


@pytest.fixture(scope="module")
def inputs(photos) -> dict[str, bytes]:
    return {
        **photos,
        "gif": gif(photos["coffee.jpg"]),
        "truncated": photos["coffee.jpg"][: len(photos["coffee.jpg"]) // 3],
        "noise": noise_png(700),  # ~1.5 MB
        "big": noise_png(540),  # ~0.9 MB each: 4 exceed the 3 MB body limit
        "bomb": black_png(3000, 3000),  # 9 Mpx in a few kB
    }


@pytest.mark.parametrize(
    ("images", "fields", "headers", "status", "code", "fragment"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_bad_rest_request(server, inputs, images, fields, headers, status, code, fragment):
    files = [(f"{i}.jpg", x if isinstance(x, bytes) else inputs[x]) for i, x in enumerate(images)]
    response = post_poses(server.url, files, headers=headers, **fields)
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert error["code"] == code
    assert fragment in error["message"]
    assert error["request_id"] == response.headers["x-request-id"]


def test_protocol_errors_use_the_error_format(server, photos):
    not_multipart = httpx.post(server.url + "/v1/poses", json={"images": []})
    assert not_multipart.status_code == 415
    assert "multipart/form-data" in not_multipart.json()["error"]["message"]
    missing = httpx.get(server.url + "/v1/nothing")
    assert missing.status_code == 404
    assert missing.json()["error"]["code"] == "not_found"
    wrong_method = httpx.get(server.url + "/v1/poses")
    assert wrong_method.status_code == 405
    assert wrong_method.json()["error"]["code"] == "method_not_allowed"


GRPC_CASES = [
    ("one image", lambda p: grpc_request([p["chelsea.jpg"]]), grpc.StatusCode.INVALID_ARGUMENT, "send 2-10 images"),
    (
        "not an image",
        lambda p: grpc_request([p["chelsea.jpg"], b"GIF89a..."]),
        grpc.StatusCode.INVALID_ARGUMENT,
        "not JPEG",
    ),
    (
        "top_k",
        lambda p: grpc_request([p["chelsea.jpg"], p["coffee.jpg"]], top_k=1000),
        grpc.StatusCode.INVALID_ARGUMENT,
        "top_k",
    ),
    (
        "box outside",
        lambda p: grpc_request([p["chelsea.jpg"], p["coffee.jpg"]], boxes=[None, [0, 0, 601, 10]]),
        grpc.StatusCode.INVALID_ARGUMENT,
        "outside the image",
    ),
    (
        "message too large",
        lambda p: grpc_request([noise_png(540, seed) for seed in range(4)]),
        grpc.StatusCode.RESOURCE_EXHAUSTED,
        "larger than max",
    ),
]


@pytest.mark.parametrize(("build", "status", "fragment"), [c[1:] for c in GRPC_CASES], ids=[c[0] for c in GRPC_CASES])
def test_bad_grpc_request(server, photos, build, status, fragment):
    channel, stub = grpc_stub(server.grpc_target)
    with channel, pytest.raises(grpc.RpcError) as raised:
        stub.EstimatePoses(build(photos), timeout=30)
    assert raised.value.code() == status
    assert fragment in raised.value.details()


def test_server_still_serves_after_the_bad_inputs(server, photos):
    # Runs after the tables above (same module, same server).
    response = post_poses(server.url, [("a", photos["chelsea.jpg"]), ("b", photos["coffee.jpg"])])
    assert response.status_code == 200
    channel, stub = grpc_stub(server.grpc_target)
    with channel:
        assert len(stub.EstimatePoses(grpc_request([photos["coffee.jpg"], photos["left.png"]]), timeout=30).images) == 2
    assert httpx.get(server.url + "/readyz").status_code == 200


def test_body_limits_are_enforced_while_reading():
    """An endless body is refused after its limit, so the reader never waits for (or keeps) the rest."""
    pulled = 0

    async def endless():
        nonlocal pulled
        yield b"--b\r\nContent-Disposition: form-data; name=images; filename=a.jpg\r\n\r\n"
        while True:
            pulled += 1
            yield b"\xff" * 65536

    async def read(max_file_bytes: int, max_body_bytes: int):
        return await read_form("multipart/form-data; boundary=b", None, endless(), max_file_bytes, max_body_bytes)

    from service.errors import ServiceError

    with pytest.raises(ServiceError, match="image 0 .* over the limit of 1000000 bytes"):
        asyncio.run(read(1_000_000, 10_000_000))
    assert pulled <= 1_000_000 // 65536 + 1
    pulled = 0
    with pytest.raises(ServiceError, match="request body is over the limit of 2000000"):
        asyncio.run(read(10_000_000, 2_000_000))
    assert pulled <= 2_000_000 // 65536 + 1

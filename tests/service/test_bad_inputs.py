"""The bad-input corpus: each bad request gets its status and an actionable message, over REST and gRPC.

Runs against a real `aden serve` process (tiny model, small limits), so the server's own peak RSS
over the whole corpus is measured (the kernel's VmHWM, reset after warm-up) and recorded for
docs/reliability.md; the server must serve normally afterwards. Inputs that a camera or an editor
legitimately produces (CMYK, 16-bit, alpha, palette, EXIF-rotated) are accepted and converted.
"""

from __future__ import annotations

import asyncio
import io
import struct
import zlib

import grpc
import httpx
import numpy as np
import pytest
from PIL import Image

from service.multipart import read_form
from tests.service.conftest import grpc_request, grpc_stub, post_poses
from tests.service.process import ServedProcess

MiB = 1024 * 1024
PEAK_RSS_BOUND = 100 * MiB  # over the warmed-up server's RSS; the limits below allow ~3 MB bodies, 4 Mpx images


@pytest.fixture(scope="module")
def served(tiny_checkpoint):
    running = ServedProcess(
        tiny_checkpoint,
        "--max-queue-delay-ms", "5",
        "--max-image-bytes", "1000000",
        "--max-request-bytes", "3000000",
        "--max-image-pixels", "4000000",
    ).start()  # fmt: skip
    yield running
    running.stop()


@pytest.fixture(scope="module")
def baseline(served, photos):
    """Warm the server up, then restart its RSS high-water mark: the corpus's peak is what it adds."""
    for _ in range(3):
        assert post_poses(served.url, [("a", photos["chelsea.jpg"]), ("b", photos["left.png"])]).status_code == 200
    served.reset_peak_rss()
    return served.rss_bytes()


def save(image: Image.Image, fmt: str, **options) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format=fmt, **options)
    return buffer.getvalue()


def noise_png(side: int, seed: int = 0) -> bytes:
    pixels = np.random.default_rng(seed).integers(0, 256, (side, side, 3), dtype=np.uint8)
    return save(Image.fromarray(pixels), "PNG")


def black_png(width: int, height: int) -> bytes:
    return save(Image.new("L", (width, height)), "PNG")


def gif(photo: bytes) -> bytes:
    return save(Image.open(io.BytesIO(photo)), "GIF")


def _chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def png_bomb(width: int, height: int) -> bytes:
    """A valid greyscale PNG of width x height zeros, compressed row by row (never held whole)."""
    compressor = zlib.compressobj(9)
    row = b"\x00" * (width + 1)
    data = b"".join(compressor.compress(row) for _ in range(height)) + compressor.flush()
    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", data) + _chunk(b"IEND", b"")


def png_header_only(width: int, height: int) -> bytes:
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(b"\x00" * 64))


def jpeg_with_size(jpeg: bytes, width: int, height: int) -> bytes:
    """The JPEG with its frame header (SOF0/SOF2) claiming width x height."""
    for marker in (b"\xff\xc0", b"\xff\xc2"):
        at = jpeg.find(marker)
        if at > 0:
            return jpeg[: at + 5] + struct.pack(">HH", height, width) + jpeg[at + 9 :]
    raise ValueError("no SOF marker")


def animated(photo: bytes, fmt: str) -> bytes:
    first = Image.open(io.BytesIO(photo)).convert("RGB").resize((96, 64))
    second = first.transpose(Image.Transpose.FLIP_LEFT_RIGHT)
    return save(first, fmt, save_all=True, append_images=[second], duration=100, loop=0)


def exif_rotated(photo: bytes) -> bytes:
    """Stored 400 x 200, EXIF orientation 6: displayed 200 x 400."""
    exif = Image.Exif()
    exif[0x0112] = 6
    return save(Image.open(io.BytesIO(photo)).resize((400, 200)), "JPEG", quality=90, exif=exif.tobytes())


@pytest.fixture(scope="module")
def inputs(photos) -> dict[str, bytes]:
    astronaut = Image.open(io.BytesIO(photos["astronaut.jpg"]))
    grey16 = Image.fromarray(np.asarray(astronaut.convert("L"), dtype=np.uint16) * 257)
    assert grey16.mode == "I;16"
    palette = astronaut.convert("P")
    palette.info["transparency"] = 0
    coffee = photos["coffee.jpg"]
    return {
        **photos,
        # Refused formats (sniffed from the bytes, whatever the name says).
        "gif": gif(coffee),
        "animated gif": animated(coffee, "GIF"),
        "tiff": save(astronaut, "TIFF"),
        "bmp": save(astronaut, "BMP"),
        "ico": save(astronaut.resize((64, 64)), "ICO"),
        "pdf": b"%PDF-1.4\n1 0 obj << /Type /Catalog >> endobj\ntrailer << /Root 1 0 R >>\n%%EOF\n",
        "svg": b'<svg xmlns="http://www.w3.org/2000/svg" width="10" height="10"><rect width="10" height="10"/></svg>',
        "animated png": animated(coffee, "PNG"),
        "animated webp": animated(coffee, "WEBP"),
        # Broken files.
        "zero": b"",
        "truncated": coffee[: len(coffee) // 3],
        "truncated png": photos["left.png"][: len(photos["left.png"]) // 3],
        "jpeg magic only": b"\xff\xd8\xff",
        "png signature only": b"\x89PNG\r\n\x1a\n",
        "corrupt jpeg": coffee[:600] + bytes(reversed(coffee[600:5000])) + coffee[5000:],
        # Sizes.
        "noise": noise_png(700),  # ~1.5 MB
        "big": noise_png(540),  # ~0.9 MB each: 4 exceed the 3 MB body limit
        "bomb": black_png(3000, 3000),  # 9 Mpx in a few kB: over our 4 Mpx
        "pillow bomb": png_bomb(20000, 20000),  # 400 Mpx of zeros in ~400 kB: over Pillow's own guard
        "huge png header": png_header_only(100_000, 100_000),
        "huge jpeg header": jpeg_with_size(coffee, 60_000, 60_000),
        "one pixel": save(Image.new("RGB", (1, 1), (200, 10, 10)), "PNG"),  # below the 32 px on each side
        "sliver": save(Image.new("RGB", (3000, 3), (10, 200, 10)), "PNG"),
        # Accepted and converted.
        "cmyk.jpg": save(astronaut.convert("CMYK"), "JPEG", quality=90),
        "grey.jpg": save(astronaut.convert("L"), "JPEG", quality=90),
        "progressive.jpg": save(astronaut, "JPEG", quality=90, progressive=True),
        "grey16.png": save(grey16, "PNG"),
        "rgba.png": save(astronaut.convert("RGBA"), "PNG"),
        "la.png": save(astronaut.convert("LA"), "PNG"),
        "palette.png": save(palette, "PNG"),
        "rgba.webp": save(astronaut.convert("RGBA"), "WEBP", lossless=True),
        "exif rotated": exif_rotated(coffee),
    }


OK2 = ["chelsea.jpg", "coffee.jpg"]
INVALID, TOO_LARGE, UNSUPPORTED, BAD = "invalid_argument", "payload_too_large", "unsupported_media_type", "bad_request"

# (id, images (names in `inputs`, or bytes), form fields, headers, status, code, message fragment)
CASES = [
    # How many images.
    ("one image", ["chelsea.jpg"], {}, {}, 422, INVALID, "send 2-10 images"),
    ("eleven images", ["chelsea.jpg"] * 11, {}, {}, 422, INVALID, "got 11"),
    ("no images", [], {"top_k": "3"}, {}, 422, INVALID, "got 0"),
    # Not an image, or a format we refuse.
    ("text named .jpg", ["chelsea.jpg", b"hello, not an image"], {}, {}, 415, UNSUPPORTED, "not JPEG"),
    ("gif", ["chelsea.jpg", "gif"], {}, {}, 415, UNSUPPORTED, "read from the bytes"),
    ("animated gif", ["chelsea.jpg", "animated gif"], {}, {}, 415, UNSUPPORTED, "not JPEG, PNG or WebP"),
    ("tiff", ["chelsea.jpg", "tiff"], {}, {}, 415, UNSUPPORTED, "not JPEG, PNG or WebP"),
    ("bmp", ["bmp", "chelsea.jpg"], {}, {}, 415, UNSUPPORTED, "image 0 is not JPEG"),
    ("ico", ["chelsea.jpg", "ico"], {}, {}, 415, UNSUPPORTED, "not JPEG"),
    ("pdf", ["chelsea.jpg", "pdf"], {}, {}, 415, UNSUPPORTED, "%PDF"),
    ("svg", ["chelsea.jpg", "svg"], {}, {}, 415, UNSUPPORTED, "not JPEG"),
    ("animated png", ["chelsea.jpg", "animated png"], {}, {}, 415, UNSUPPORTED, "animated (2 frames)"),
    ("animated webp", ["chelsea.jpg", "animated webp"], {}, {}, 415, UNSUPPORTED, "animated (2 frames)"),
    # Broken files.
    ("zero bytes", ["chelsea.jpg", "zero"], {}, {}, 422, INVALID, "image 1 is empty"),
    ("truncated jpeg", ["chelsea.jpg", "truncated"], {}, {}, 422, INVALID, "could not be decoded"),
    ("truncated png", ["chelsea.jpg", "truncated png"], {}, {}, 422, INVALID, "could not be decoded as PNG"),
    ("jpeg magic only", ["chelsea.jpg", "jpeg magic only"], {}, {}, 422, INVALID, "could not be decoded as JPEG"),
    ("png signature only", ["chelsea.jpg", "png signature only"], {}, {}, 422, INVALID, "could not be decoded"),
    ("corrupt jpeg", ["chelsea.jpg", "corrupt jpeg"], {}, {}, 422, INVALID, "could not be decoded"),
    # Sizes.
    ("image too large", ["chelsea.jpg", "noise"], {}, {}, 413, TOO_LARGE, "over the limit of 1000000 bytes"),
    ("body too large", ["big"] * 4, {}, {}, 413, TOO_LARGE, "request body"),
    ("too many pixels", ["chelsea.jpg", "bomb"], {}, {}, 413, TOO_LARGE, "pixels, over the limit"),
    ("decompression bomb", ["chelsea.jpg", "pillow bomb"], {}, {}, 413, TOO_LARGE, "pixels"),
    ("huge png dimensions", ["chelsea.jpg", "huge png header"], {}, {}, 413, TOO_LARGE, "pixels"),
    ("huge jpeg dimensions", ["huge jpeg header", "chelsea.jpg"], {}, {}, 413, TOO_LARGE, "image 0 has too many"),
    ("one pixel", ["chelsea.jpg", "one pixel"], {}, {}, 422, INVALID, "1 x 1 pixels, below the minimum of 32 pixels"),
    ("sliver", ["sliver", "chelsea.jpg"], {}, {}, 422, INVALID, "image 0 is 3000 x 3 pixels, below the minimum"),
    # Boxes.
    ("boxes not json", OK2, {"boxes": "[1, 2"}, {}, 400, BAD, "not valid JSON"),
    ("boxes not a list", OK2, {"boxes": '{"a": 1}'}, {}, 422, INVALID, "list"),
    ("one box for two", OK2, {"boxes": "[null]"}, {}, 422, INVALID, "1 boxes for 2"),
    ("three boxes for two", OK2, {"boxes": "[null, null, null]"}, {}, 422, INVALID, "3 boxes for 2"),
    ("box outside", OK2, {"boxes": "[null, [10, 10, 700, 300]]"}, {}, 422, INVALID, "outside the image (600 x 400"),
    ("negative box", OK2, {"boxes": "[[-5, 0, 100, 100], null]"}, {}, 422, INVALID, "outside the image"),
    ("empty box", OK2, {"boxes": "[[50, 50, 40, 90], null]"}, {}, 422, INVALID, "empty"),
    ("NaN in a box", OK2, {"boxes": "[[NaN, 0, 10, 10], null]"}, {}, 422, INVALID, "non-finite"),
    ("Infinity in a box", OK2, {"boxes": "[null, [0, 0, Infinity, 10]]"}, {}, 422, INVALID, "non-finite"),
    ("three numbers", OK2, {"boxes": "[[1, 2, 3], null]"}, {}, 422, INVALID, "4 numbers"),
    ("strings in a box", OK2, {"boxes": '[["0", "0", "9", "9"], null]'}, {}, 422, INVALID, "4 numbers"),
    ("booleans in a box", OK2, {"boxes": "[[true, 0, 9, 9], null]"}, {}, 422, INVALID, "4 numbers"),
    ("boxes field huge", OK2, {"boxes": "[" + "null, " * 20000 + "null]"}, {}, 400, BAD, "over 65536 bytes"),
    # top_k.
    ("top_k zero", OK2, {"top_k": "0"}, {}, 422, INVALID, "between 1 and M = 64"),
    ("top_k negative", OK2, {"top_k": "-3"}, {}, 422, INVALID, "got -3"),
    ("top_k over M", OK2, {"top_k": "65"}, {}, 422, INVALID, "between 1 and M"),
    ("top_k enormous", OK2, {"top_k": "1" + "0" * 30}, {}, 422, INVALID, "between 1 and M"),
    ("top_k text", OK2, {"top_k": "five"}, {}, 422, INVALID, "integer"),
    ("top_k float", OK2, {"top_k": "2.5"}, {}, 422, INVALID, "integer"),
    ("top_k NaN", OK2, {"top_k": "NaN"}, {}, 422, INVALID, "integer"),
    # Form and headers.
    ("unknown field", OK2, {"topk": "3"}, {}, 400, BAD, "unknown form fields"),
    ("bad timeout", OK2, {}, {"X-Request-Timeout-Ms": "soon"}, 400, BAD, "milliseconds"),
    ("negative timeout", OK2, {}, {"X-Request-Timeout-Ms": "-5"}, 400, BAD, ">= 0"),
    ("NaN timeout", OK2, {}, {"X-Request-Timeout-Ms": "nan"}, 400, BAD, ">= 0"),
]


def _files(inputs, images):
    return [(f"{i}.jpg", x if isinstance(x, bytes) else inputs[x]) for i, x in enumerate(images)]


@pytest.mark.parametrize(
    ("images", "fields", "headers", "status", "code", "fragment"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_bad_rest_request(served, baseline, inputs, images, fields, headers, status, code, fragment):
    response = post_poses(served.url, _files(inputs, images), headers=headers, **fields)
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert error["code"] == code
    assert fragment in error["message"]
    assert error["request_id"] == response.headers["x-request-id"]


BOUNDARY = "XyZ"
MULTIPART = f"multipart/form-data; boundary={BOUNDARY}"


def _part(name: str, body: bytes, filename: str | None = "a.jpg") -> bytes:
    disposition = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
    return f"--{BOUNDARY}\r\nContent-Disposition: {disposition}\r\n\r\n".encode() + body + b"\r\n"


# (id, content type, body, status, code, fragment): requests that are not a well-formed form at all.
RAW_CASES = [
    ("json body", "application/json", b'{"images": []}', 415, UNSUPPORTED, "send multipart/form-data"),
    ("text body", "text/plain", b"hello", 415, UNSUPPORTED, "got text/plain"),
    ("urlencoded", "application/x-www-form-urlencoded", b"images=a", 415, UNSUPPORTED, "multipart/form-data"),
    ("no content type", None, b"--x--", 415, UNSUPPORTED, "no Content-Type"),
    ("no boundary", "multipart/form-data", b"--x\r\n", 400, BAD, "no boundary"),
    ("garbage", MULTIPART, b"\x00\x01 this is not a multipart body at all", 400, BAD, "malformed"),
    ("no closing boundary", MULTIPART, _part("images", b"\xff\xd8\xff"), 400, BAD, "ended before its closing"),
    (
        "part without a name",
        MULTIPART,
        f"--{BOUNDARY}\r\nContent-Disposition: form-data\r\n\r\nx\r\n--{BOUNDARY}--\r\n".encode(),
        400,
        BAD,
        "no Content-Disposition name",
    ),
    (
        "too many parts",
        MULTIPART,
        b"".join(_part("images", b"\xff\xd8\xff", f"{i}.jpg") for i in range(33)) + f"--{BOUNDARY}--\r\n".encode(),
        400,
        BAD,
        "more than 32 parts",
    ),
    (
        "top_k given twice",
        MULTIPART,
        _part("top_k", b"2", None) + _part("top_k", b"3", None) + f"--{BOUNDARY}--\r\n".encode(),
        400,
        BAD,
        "give the form field 'top_k' once",
    ),
    ("empty body", MULTIPART, b"", 400, BAD, "ended before its closing boundary"),
]


@pytest.mark.parametrize(
    ("content_type", "body", "status", "code", "fragment"), [c[1:] for c in RAW_CASES], ids=[c[0] for c in RAW_CASES]
)
def test_malformed_rest_request(served, baseline, content_type, body, status, code, fragment):
    headers = {} if content_type is None else {"Content-Type": content_type}
    response = httpx.post(served.url + "/v1/poses", content=body, headers=headers, timeout=30)
    assert response.status_code == status, response.text
    assert response.json()["error"]["code"] == code
    assert fragment in response.json()["error"]["message"]


def test_protocol_errors_use_the_error_format(served, baseline):
    missing = httpx.get(served.url + "/v1/nothing")
    assert missing.status_code == 404
    assert missing.json()["error"]["code"] == "not_found"
    wrong_method = httpx.get(served.url + "/v1/poses")
    assert wrong_method.status_code == 405
    assert wrong_method.json()["error"]["code"] == "method_not_allowed"


ACCEPTED = [
    "cmyk.jpg",
    "grey.jpg",
    "progressive.jpg",
    "grey16.png",
    "rgba.png",
    "la.png",
    "palette.png",
    "rgba.webp",
    "exif rotated",
]


@pytest.mark.parametrize("name", ACCEPTED)
def test_legitimate_variants_are_accepted_on_both_transports(served, baseline, inputs, name):
    response = post_poses(served.url, _files(inputs, ["chelsea.jpg", name]), top_k=2)
    assert response.status_code == 200, response.text
    assert [len(image["hypotheses"]) for image in response.json()["images"]] == [1, 2]
    channel, stub = grpc_stub(served.grpc_target)
    with channel:
        answer = stub.EstimatePoses(grpc_request([inputs[name], inputs["coffee.jpg"]], top_k=2), timeout=30)
    assert len(answer.images) == 2


def test_exif_orientation_is_applied_before_boxes(served, baseline, inputs):
    """Stored 400 x 200, displayed 200 x 400: a box is checked against the displayed photo."""
    files = _files(inputs, ["chelsea.jpg", "exif rotated"])
    assert post_poses(served.url, files, boxes="[null, [0, 0, 200, 400]]").status_code == 200
    wrong = post_poses(served.url, files, boxes="[null, [0, 0, 400, 200]]")
    assert wrong.status_code == 422
    assert "outside the image (200 x 400 pixels after EXIF orientation)" in wrong.json()["error"]["message"]


def _grpc(images, boxes=None, top_k=0):
    return lambda p: grpc_request([p[x] if isinstance(x, str) else x for x in images], boxes, top_k)


A, B = "chelsea.jpg", "coffee.jpg"
ARG, BIG = grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.RESOURCE_EXHAUSTED
GRPC_CASES = [
    ("one image", _grpc([A]), ARG, "send 2-10 images"),
    ("eleven images", _grpc([A] * 11), ARG, "got 11"),
    ("no images", _grpc([]), ARG, "got 0"),
    ("not an image", _grpc([A, b"GIF89a..."]), ARG, "not JPEG"),
    ("gif", _grpc([A, "gif"]), ARG, "not JPEG, PNG or WebP"),
    ("tiff", _grpc([A, "tiff"]), ARG, "not JPEG, PNG or WebP"),
    ("animated png", _grpc([A, "animated png"]), ARG, "animated"),
    ("zero bytes", _grpc(["zero", A]), ARG, "image 0 is empty"),
    ("truncated jpeg", _grpc([A, "truncated"]), ARG, "could not be decoded as JPEG"),
    ("truncated png", _grpc([A, "truncated png"]), ARG, "could not be decoded as PNG"),
    ("too many pixels", _grpc([A, "bomb"]), ARG, "over the limit of 4000000"),
    ("decompression bomb", _grpc([A, "pillow bomb"]), ARG, "pixels"),
    ("huge jpeg dimensions", _grpc([A, "huge jpeg header"]), ARG, "pixels"),
    ("one pixel", _grpc([A, "one pixel"]), ARG, "below the minimum of 32 pixels on each side"),
    ("sliver", _grpc([A, "sliver"]), ARG, "3000 x 3 pixels, below the minimum"),
    ("image over the byte limit", _grpc([A, "noise"]), ARG, "over the limit of 1000000"),
    ("message too large", lambda p: grpc_request([noise_png(540, seed) for seed in range(4)]), BIG, "larger than max"),
    ("top_k over M", _grpc([A, B], top_k=1000), ARG, "top_k"),
    ("top_k max uint32", _grpc([A, B], top_k=2**32 - 1), ARG, "top_k"),
    ("box outside", _grpc([A, B], [None, [0, 0, 601, 10]]), ARG, "outside the image"),
    ("negative box", _grpc([A, B], [[-1, -1, 10, 10], None]), ARG, "outside the image"),
    ("NaN box", _grpc([A, B], [None, [float("nan"), 0, 10, 10]]), ARG, "non-finite"),
    ("infinite box", _grpc([A, B], [None, [0, 0, float("inf"), 10]]), ARG, "non-finite"),
    ("empty box", _grpc([A, B], [None, [5, 5, 5, 9]]), ARG, "empty"),
]


@pytest.mark.parametrize(("build", "status", "fragment"), [c[1:] for c in GRPC_CASES], ids=[c[0] for c in GRPC_CASES])
def test_bad_grpc_request(served, baseline, inputs, build, status, fragment):
    channel, stub = grpc_stub(served.grpc_target)
    with channel, pytest.raises(grpc.RpcError) as raised:
        stub.EstimatePoses(build(inputs), timeout=30)
    assert raised.value.code() == status
    assert fragment in raised.value.details()


@pytest.mark.parametrize(
    "payload",
    [
        b"\xff\xff\xff\xff\xff",
        b"\x0a\x05abc",
        b"\x0a\x03\x0a\x81\x80",
        b"\x10\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff\x01",
    ],
    ids=["varint overflow", "short field", "nested truncated", "overlong varint"],
)
def test_malformed_protobuf_is_invalid_argument(served, baseline, payload):
    """Bytes that are not an EstimatePosesRequest: INVALID_ARGUMENT with a message, not gRPC's INTERNAL."""
    with grpc.insecure_channel(served.grpc_target) as channel:
        call = channel.unary_unary("/pose.v1.PoseService/EstimatePoses")  # bytes in, bytes out
        with pytest.raises(grpc.RpcError) as raised:
            call(payload, timeout=10)
    assert raised.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "not a valid pose.v1.EstimatePosesRequest" in raised.value.details()


def test_server_serves_normally_after_the_corpus_and_its_memory_stayed_bounded(served, baseline, photos, figures):
    # Runs after the tables above (same module, same server process).
    response = post_poses(served.url, [("a", photos["chelsea.jpg"]), ("b", photos["coffee.jpg"])])
    assert response.status_code == 200
    channel, stub = grpc_stub(served.grpc_target)
    with channel:
        assert len(stub.EstimatePoses(grpc_request([photos["coffee.jpg"], photos["left.png"]]), timeout=30).images) == 2
    assert httpx.get(served.url + "/readyz").status_code == 200
    assert served.sample("aden_requests", "aden_requests_total", transport="rest", code="500") == 0
    assert served.sample("aden_requests", "aden_requests_total", transport="grpc", code="INTERNAL") == 0
    peak = served.peak_rss_bytes()
    cases = len(CASES) + len(RAW_CASES) + 2 * len(ACCEPTED) + len(GRPC_CASES) + 4
    figures.record(
        "bad_input_corpus",
        cases=cases,
        rest_cases=len(CASES) + len(RAW_CASES) + len(ACCEPTED),
        grpc_cases=len(GRPC_CASES) + len(ACCEPTED) + 4,
        baseline_rss_mib=round(baseline / MiB, 1),
        peak_rss_mib=round(peak / MiB, 1),
        peak_over_baseline_mib=round((peak - baseline) / MiB, 1),
        bound_mib=PEAK_RSS_BOUND / MiB,
        limits={"max_image_bytes": 1_000_000, "max_request_bytes": 3_000_000, "max_image_pixels": 4_000_000},
    )
    assert cases >= 40
    assert peak - baseline < PEAK_RSS_BOUND, f"peak RSS {peak / MiB:.0f} MiB, {baseline / MiB:.0f} MiB before"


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

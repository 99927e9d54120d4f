"""Fuzzing, bounded in time: schemathesis against /openapi.json (never a 5xx), hypothesis on decode-and-validate.

The default run spends a few seconds per target; `pytest -m slow` runs the same properties with many
more examples. Any exception other than a ServiceError out of the decode path would be a 500.
"""

from __future__ import annotations

import asyncio
import io
import json

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from service.decoding import prepare_image
from service.errors import ServiceError
from service.multipart import read_form
from service.rest.poses import parse_boxes, parse_top_k
from tests.service.conftest import ServerThread, settings_for

SIZE = 64
QUICK = settings(max_examples=120, deadline=None, suppress_health_check=list(HealthCheck), database=None)
LONG = settings(max_examples=5000, deadline=None, suppress_health_check=list(HealthCheck), database=None)


def _seeds() -> dict[str, bytes]:
    rng = np.random.default_rng(0)
    image = Image.fromarray(rng.integers(0, 256, (48, 40, 3), dtype=np.uint8))
    out = {}
    for fmt, options in (("JPEG", {"quality": 80}), ("PNG", {}), ("WEBP", {"quality": 60})):
        buffer = io.BytesIO()
        image.save(buffer, format=fmt, **options)
        out[fmt] = buffer.getvalue()
    buffer = io.BytesIO()
    image.convert("RGBA").save(buffer, format="PNG")
    out["RGBA"] = buffer.getvalue()
    return out


SEEDS = _seeds()


@st.composite
def mutated_images(draw) -> bytes:
    """A valid JPEG, PNG or WebP with bytes flipped, inserted, removed, or cut off."""
    data = bytearray(SEEDS[draw(st.sampled_from(sorted(SEEDS)))])
    for _ in range(draw(st.integers(0, 8))):
        at = draw(st.integers(0, len(data) - 1))
        kind = draw(st.sampled_from(["flip", "insert", "delete", "cut"]))
        if kind == "flip":
            data[at] = draw(st.integers(0, 255))
        elif kind == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "delete":
            del data[at : at + draw(st.integers(1, 16))]
        elif at > 4:
            del data[at:]
        if not data:
            break
    return bytes(data)


boxes = st.one_of(
    st.none(), st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers()), max_size=5)
)


def refusal(function, *args, **kwargs) -> tuple[object, ServiceError | None]:
    """(result, None), or (None, the ServiceError): any other exception fails the test."""
    try:
        return function(*args, **kwargs), None
    except ServiceError as error:
        return None, error


def _decode(data: bytes, box) -> None:
    prepared, error = refusal(prepare_image, data, box, SIZE, 2_000_000, 0)
    if error is not None:
        assert error.kind.http_status in (413, 415, 422)
        assert error.message
        return
    crop, params, _ = prepared  # and the box the crop was drawn around
    assert crop.shape == (3, SIZE, SIZE)
    assert crop.dtype == torch.uint8
    assert bool(params.isfinite().all())


@QUICK
@given(data=st.one_of(mutated_images(), st.binary(max_size=256)), box=boxes)
def test_decode_and_validate_never_fails_unexpectedly(data, box):
    _decode(data, box)


@pytest.mark.slow
@LONG
@given(data=st.one_of(mutated_images(), st.binary(max_size=2048)), box=boxes)
def test_decode_and_validate_never_fails_unexpectedly_long(data, box):
    _decode(data, box)


json_values = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=3), children, max_size=3),
    max_leaves=20,
)


@QUICK
@given(
    boxes_text=st.one_of(st.text(max_size=60), json_values.map(json.dumps)),
    top_k_text=st.one_of(st.none(), st.text(max_size=12), st.integers().map(str)),
)
def test_form_fields_parse_or_explain(boxes_text, top_k_text):
    for parse, text in ((parse_boxes, boxes_text), (parse_top_k, top_k_text)):
        _, error = refusal(parse, text)
        assert error is None or error.kind.http_status in (400, 422)


def _multipart_bodies():
    part = st.builds(
        lambda name, filename, body: (
            b'--b\r\nContent-Disposition: form-data; name="' + name + b'"' + filename + b"\r\n\r\n" + body + b"\r\n"
        ),
        st.sampled_from([b"images", b"boxes", b"top_k", b"x", b""]),
        st.sampled_from([b"", b'; filename="a.jpg"']),
        st.binary(max_size=64),
    )
    return st.builds(
        lambda parts, tail, noise: b"".join(parts) + tail + noise,
        st.lists(part, max_size=6),
        st.sampled_from([b"--b--\r\n", b"--b--", b"", b"--b"]),
        st.binary(max_size=16),
    )


@QUICK
@given(body=st.one_of(_multipart_bodies(), st.binary(max_size=300)), split=st.integers(1, 64))
def test_multipart_reader_parses_or_explains(body, split):
    async def chunks():
        for start in range(0, len(body), split):
            yield body[start : start + split]

    form, error = refusal(
        lambda: asyncio.run(read_form("multipart/form-data; boundary=b", None, chunks(), 100, 400, max_parts=5))
    )
    if error is not None:
        assert error.kind.http_status in (400, 413)
        return
    assert sum(len(v) for v in form.files.values()) + sum(len(v) for v in form.fields.values()) <= 5


# schemathesis: the published API, generated requests, against a real server.
@pytest.fixture(scope="module")
def api(tiny_checkpoint):
    running = ServerThread(
        settings_for(tiny_checkpoint, max_queue_delay_ms=1, max_image_bytes=200_000, max_request_bytes=1_000_000)
    ).start()
    yield running
    running.stop()


def _fuzz_api(api, examples: int) -> dict[str, int]:
    import schemathesis

    schema = schemathesis.openapi.from_url(api.url + "/openapi.json")
    statuses: dict[str, int] = {}
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 5

    def fuzz(operation) -> None:
        @settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        @given(
            case=st.one_of(
                operation.as_strategy(schemathesis.GenerationMode.POSITIVE),
                operation.as_strategy(schemathesis.GenerationMode.NEGATIVE),
            )
        )
        def call(case):
            response = case.call(base_url=api.url, timeout=30)
            key = f"{operation.method.upper()} {operation.path} {response.status_code}"
            statuses[key] = statuses.get(key, 0) + 1
            # 504 is the documented answer to a request whose own deadline (X-Request-Timeout-Ms) passed.
            deadline = response.status_code == 504 and '"deadline_exceeded"' in response.text
            assert response.status_code < 500 or deadline, f"{key}: {response.text[:300]}"

        call()

    for operation in operations:
        fuzz(operation)
    return statuses


def test_schemathesis_finds_no_server_error(api, figures):
    statuses = _fuzz_api(api, examples=25)
    figures.record("schemathesis", examples_per_operation=25, statuses=statuses)
    assert any(key.startswith("POST /v1/poses") for key in statuses)


@pytest.mark.slow
def test_schemathesis_finds_no_server_error_long(api, figures):
    statuses = _fuzz_api(api, examples=500)
    figures.record("schemathesis_long", examples_per_operation=500, statuses=statuses)

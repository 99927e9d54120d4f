"""POST /v1/poses: decode the multipart form into a PoseQuery, encode the answer as JSON."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request, Response
from starlette.requests import ClientDisconnect

from service.engine import GEOMETRY_VALUES, PoseEngine, PoseQuery
from service.errors import ErrorKind, ServiceError, bad_request, invalid
from service.multipart import FILE_FIELD, Form, read_form
from service.observe import record_request
from service.schemas import ErrorResponse, PosesResponse, poses_response

log = logging.getLogger("aden.rest")
router = APIRouter(prefix="/v1", tags=["poses"])
TIMEOUT_HEADER = "x-request-timeout-ms"


async def get_engine(request: Request) -> PoseEngine:
    """Async: FastAPI runs a plain-def dependency in a worker thread, a thread hop on every request."""
    return request.app.state.engine


Engine = Annotated[PoseEngine, Depends(get_engine)]

_FORM_SCHEMA: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": [FILE_FIELD],
                    "properties": {
                        FILE_FIELD: {
                            "type": "array",
                            "items": {"type": "string", "format": "binary"},
                            "description": "2-10 JPEG, PNG or WebP photos in view order; the first is the reference",
                        },
                        "boxes": {
                            "type": "string",
                            "description": "JSON list, one [x0, y0, x1, y1] (pixels) or null per image",
                            "example": "[null, [120, 40, 380, 300]]",
                        },
                        "top_k": {"type": "integer", "minimum": 1, "description": "hypotheses per image (default 5)"},
                        "geometry": {
                            "type": "string",
                            "enum": list(GEOMETRY_VALUES),
                            "default": GEOMETRY_VALUES[0],
                            "description": "on: the photos' SIFT matches guide the ranking (each pair (first photo, "
                            "photo i) is checked against every hypothesis of photo i, and its essential-matrix "
                            "rotation joins them); each photo after the first then reports geometry_inliers. Costs "
                            "extra latency (features of every photo at up to 1024 px, a match per pair). off "
                            "(default): the model alone. Anything else is refused (422)",
                        },
                    },
                }
            }
        },
    },
    "parameters": [
        {
            "name": "X-Request-Timeout-Ms",
            "in": "header",
            "required": False,
            "schema": {"type": "number"},
            "description": "the request's deadline in milliseconds; once passed it is answered 504, never computed",
        },
        {"name": "X-Request-ID", "in": "header", "required": False, "schema": {"type": "string"}},
    ],
}
_ERRORS: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorResponse, "description": text}
    for status, text in {
        400: "malformed request",
        413: "image or body too large",
        415: "not multipart, or an image that is not JPEG, PNG or WebP",
        422: "invalid images, boxes, top_k or geometry",
        429: "overloaded: retry after Retry-After seconds",
        500: "the model failed on this request's batch",
        503: "warming up or shutting down",
        504: "deadline passed before the request was computed",
    }.items()
}


def _single(form: Form, name: str) -> str | None:
    values = form.fields.get(name, [])
    if len(values) > 1:
        raise bad_request(f"give the form field {name!r} once, got it {len(values)} times")
    return values[0] if values else None


def parse_boxes(text: str | None) -> list[list[float] | None] | None:
    if text is None or not text.strip():
        return None
    try:
        boxes = json.loads(text)
    except json.JSONDecodeError as error:
        raise bad_request(f"boxes is not valid JSON ({error.msg}): send e.g. [null, [10, 20, 200, 220]]") from error
    if not isinstance(boxes, list):
        raise invalid("boxes must be a JSON list with one [x0, y0, x1, y1] or null per image")
    for index, box in enumerate(boxes):
        if box is None:
            continue
        ok = isinstance(box, list) and len(box) == 4
        if not ok or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in box):
            raise invalid(f"box of image {index} must be [x0, y0, x1, y1] (4 numbers, pixels) or null, got {box}")
    return boxes


def parse_top_k(text: str | None) -> int | None:
    if text is None or not text.strip():
        return None
    try:
        return int(text)
    except ValueError as error:
        raise invalid(f"top_k must be an integer, got {text!r}") from error


def parse_geometry(text: str | None) -> bool:
    """The form field `geometry`: off (the default, also when absent or empty) or on."""
    if text is None or not text.strip():
        return False
    value = text.strip().lower()
    if value not in GEOMETRY_VALUES:
        allowed = " or ".join(repr(v) for v in GEOMETRY_VALUES)
        raise invalid(f"geometry must be {allowed} (default {GEOMETRY_VALUES[0]!r}), got {text!r}")
    return value == "on"


def parse_timeout(headers: Any) -> float | None:
    value = headers.get(TIMEOUT_HEADER)
    if value is None:
        return None
    try:
        milliseconds = float(value)
    except ValueError as error:
        raise bad_request(f"X-Request-Timeout-Ms must be a number of milliseconds, got {value!r}") from error
    if not math.isfinite(milliseconds) or milliseconds < 0:
        raise bad_request(f"X-Request-Timeout-Ms must be >= 0, got {value!r}")
    return milliseconds / 1000


async def _until_disconnected(request: Request) -> None:
    """Returns when the client goes away (the body is already read, so only a disconnect can arrive)."""
    while True:
        message = await request.receive()
        if message["type"] == "http.disconnect":
            return


@router.post(
    "/poses",
    response_model=PosesResponse,
    responses=_ERRORS,
    openapi_extra=_FORM_SCHEMA,
    summary="Rank camera pose hypotheses for 2-10 photos of one object",
)
async def estimate_poses(request: Request, engine: Engine) -> Response:
    started = time.monotonic()
    rid: str = request.state.request_id
    answer, error, code = None, None, "200"
    try:
        query = await _read_query(request, engine, rid, started)
        work = asyncio.ensure_future(engine.estimate(query))
        watcher = asyncio.ensure_future(_until_disconnected(request))
        try:
            await asyncio.wait({work, watcher}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            watcher.cancel()
        if not work.done():  # the client left: drop the work that is not computed yet
            work.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await work
            code = "499"
            raise ServiceError(ErrorKind.UNAVAILABLE, "the client disconnected")
        answer = work.result()
        # The model validated on construction, so its JSON goes out as is: returned as a model, FastAPI would
        # validate it again and encode it through jsonable_encoder, 10-30x the cost of model_dump_json (a few ms
        # for 9 photos). response_model above still documents the schema.
        body = poses_response(answer, engine.info).model_dump_json()
        return Response(body, media_type="application/json")
    except ServiceError as failure:
        error = failure
        code = code if code == "499" else str(failure.kind.http_status)
        raise
    except ClientDisconnect:  # gone in the middle of its upload: nothing to answer, nothing was queued
        code = "499"
        error = ServiceError(ErrorKind.UNAVAILABLE, "the client disconnected during the upload")
        raise error from None
    except Exception as failure:
        log.exception("unexpected error in POST /v1/poses")
        error = ServiceError(ErrorKind.INTERNAL, f"internal error ({type(failure).__name__}); retry the request")
        code = "500"
        raise error from failure
    finally:
        record_request(engine.metrics, "rest", rid, code, started, answer=answer, error=error, route="/v1/poses")


async def _read_query(request: Request, engine: PoseEngine, rid: str, started: float) -> PoseQuery:
    engine.check_admission()  # answer 503 / 429 before reading megabytes
    settings = engine.settings
    form = await read_form(
        request.headers.get("content-type"),
        request.headers.get("content-length"),
        request.stream(),
        settings.max_image_bytes,
        settings.max_request_bytes,
        settings.max_form_parts,
    )
    unknown = set(form.fields) - {"boxes", "top_k", "geometry"} | set(form.files) - {FILE_FIELD}
    if unknown:
        raise bad_request(f"unknown form fields {sorted(unknown)}: send images, boxes, top_k and geometry")
    images = [bytes(part.data) for part in form.files.get(FILE_FIELD, [])]
    return PoseQuery(
        images=images,
        boxes=parse_boxes(_single(form, "boxes")),
        top_k=parse_top_k(_single(form, "top_k")),
        geometry=parse_geometry(_single(form, "geometry")),
        request_id=rid,
        timeout_s=parse_timeout(request.headers),
        received=started,
    )

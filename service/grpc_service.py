"""The gRPC transport: pose.v1.PoseService over grpc.aio, plus grpc.health.v1 and server reflection.

The servicer decodes the request into a PoseQuery and encodes the PoseAnswer (or the ServiceError)
back; the call's deadline becomes the query's timeout, and a cancelled call cancels its work.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Sequence
from typing import NoReturn

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_health.v1._async import HealthServicer
from grpc_reflection.v1alpha import reflection

from model.modes import Modes, set_confidence
from model.postprocess import ImagePoses
from service.decoding import PhotoBox
from service.engine import ModelInfo, PoseAnswer, PoseEngine, PoseQuery, Timing
from service.errors import ErrorKind, ServiceError, invalid
from service.grpc_limits import MessageClockInterceptor, cap_options
from service.grpc_stubs import pose_service_pb2 as pb
from service.grpc_stubs import pose_service_pb2_grpc as pb_grpc
from service.logs import log_request
from service.observe import REQUEST_ID_HEADER, record_request, request_id
from service.security import ApiKeys, GuardInterceptor, MalformedRequest
from service.session_time import SessionLimits, SessionTimer
from service.sessions import CaptureStream, Frame, FrameResult, FrameStatus, SessionSlots
from service.settings import ServiceSettings

log = logging.getLogger("aden.grpc")
SERVICE_NAME = pb.DESCRIPTOR.services_by_name["PoseService"].full_name  # "pose.v1.PoseService"


def _unit(value: float) -> float:
    return min(1.0, max(0.0, float(value)))  # float32 sums can overshoot 1 by an ulp


def encode_modes(modes: Modes | None) -> list[pb.PoseMode]:
    if modes is None:
        return []
    return [
        pb.PoseMode(
            rotation=modes.rotations[k].reshape(9).tolist(),
            quaternion_xyzw=modes.quaternions[k].tolist(),
            translation=modes.translations[k].tolist(),
            probability=_unit(float(modes.probabilities[k])),
            spread_deg=max(0.0, float(modes.spreads_deg[k])),
            size=int(modes.sizes[k]),
        )
        for k in range(len(modes))
    ]


_BOX_SOURCE = {"client": pb.BOX_SOURCE_CLIENT, "found": pb.BOX_SOURCE_FOUND, "centre": pb.BOX_SOURCE_CENTRE}


def encode_box(box: PhotoBox | None) -> dict:
    """The ImagePoses fields of the box a photo's crop was drawn around (none: an answer without boxes)."""
    if box is None:
        return {}
    x0, y0, x1, y1 = box.box
    return {"box": pb.Box(x0=x0, y0=y0, x1=x1, y1=y1), "box_source": _BOX_SOURCE[box.source]}


def encode_image(
    index: int, image: ImagePoses, geometry_reached: bool | None = None, box: PhotoBox | None = None
) -> pb.ImagePoses:
    hypotheses = [
        pb.Hypothesis(
            rotation=image.rotations[k].reshape(9).tolist(),
            quaternion_xyzw=image.quaternions[k].tolist(),
            translation=image.translations[k].tolist(),
            probability=_unit(float(image.probabilities[k])),
            discriminator_probability=_unit(float(image.discriminator_probabilities[k])),
        )
        for k in range(len(image.probabilities))
    ]
    return pb.ImagePoses(
        index=index,
        hypotheses=hypotheses,
        geometry_inliers=image.geometry_inliers,
        modes=encode_modes(image.modes),
        mass_within_15deg=_unit(image.mass_within_15deg),
        symmetric=image.symmetric,
        geometry_reached=geometry_reached,
        **encode_box(box),
    )


def encode_response(
    request_id: str, images: Sequence[pb.ImagePoses], confidence: float, timing: Timing, info: ModelInfo
) -> pb.EstimatePosesResponse:
    return pb.EstimatePosesResponse(
        request_id=request_id,
        images=images,
        confidence=_unit(confidence),
        model=pb.ModelInfo(
            name=info.name, version=info.version, preset=info.preset, camera_convention=info.camera_convention
        ),
        timing=pb.Timing(
            queue_seconds=timing.queue_s,
            preprocess_seconds=timing.preprocess_s,
            inference_seconds=timing.inference_s,
            total_seconds=timing.total_s,
        ),
    )


def encode_answer(answer: PoseAnswer, info: ModelInfo) -> pb.EstimatePosesResponse:
    boxes: list[PhotoBox | None] = list(answer.boxes) or [None] * len(answer.images)
    images = [
        encode_image(index, image, box=box) for index, (image, box) in enumerate(zip(answer.images, boxes, strict=True))
    ]
    confidence = set_confidence([image.mass_within_15deg for image in answer.images])
    return encode_response(answer.request_id, images, confidence, answer.timing, info)


def decode_request(request: pb.EstimatePosesRequest, rid: str, timeout_s: float | None, started: float) -> PoseQuery:
    boxes = [[i.box.x0, i.box.y0, i.box.x1, i.box.y1] if i.HasField("box") else None for i in request.images]
    return PoseQuery(
        images=[image.data for image in request.images],
        boxes=boxes if any(box is not None for box in boxes) else None,
        top_k=request.top_k or None,
        geometry=request.geometry,
        request_id=rid,
        timeout_s=timeout_s,
        received=started,
    )


_STATUS = {
    FrameStatus.ADDED: pb.FRAME_STATUS_ADDED,
    FrameStatus.NOT_REACHED: pb.FRAME_STATUS_NOT_REACHED,
    FrameStatus.REJECTED: pb.FRAME_STATUS_REJECTED,
}


def decode_frame(request: pb.StreamPosesRequest, received: float) -> Frame:
    image = request.image
    box = [image.box.x0, image.box.y0, image.box.x1, image.box.y1] if image.HasField("box") else None
    k = request.intrinsics
    intrinsics = (k.fx, k.fy, k.cx, k.cy) if request.HasField("intrinsics") else None
    return Frame(image.data, box, intrinsics, received)


class StreamEncoder:
    """A session's answers as StreamPosesResponses: each frame's ImagePoses is encoded once, and again only when its
    answer is computed again (a session of 200 frames re-sends 200 frames' poses after each frame)."""

    def __init__(self, request_id: str, info: ModelInfo) -> None:
        self.request_id = request_id
        self.info = info
        self._images: list[pb.ImagePoses] = []

    def response(self, result: FrameResult) -> pb.StreamPosesResponse:
        del self._images[len(result.answers) :]
        self._images += [pb.ImagePoses()] * (len(result.answers) - len(self._images))
        for i in result.recomputed:
            reached = None if result.reached is None else result.reached[i]
            box = result.boxes[i] if i < len(result.boxes) else None
            self._images[i] = encode_image(i, result.answers[i], reached, box)
        return pb.StreamPosesResponse(
            poses=encode_response(self.request_id, self._images, result.confidence, result.timing, self.info),
            frame_count=len(result.answers),
            changed_frames=result.changed,
            frame_index=result.index,
            status=_STATUS[result.status],
            status_message=result.message,
        )


async def next_frame(
    context: grpc.aio.ServicerContext, timer: SessionTimer, closing: asyncio.Event
) -> pb.StreamPosesRequest | None:
    """The session's next message, or None at the client's end of the stream; a ServiceError when none comes before
    the timer's bound (idle, rate, length: service/session_time.py) or the server drains first. A cancel of the
    caller cancels the read."""
    due = timer.due()
    read = asyncio.ensure_future(context.read())
    drain = asyncio.ensure_future(closing.wait())
    expiry = asyncio.ensure_future(timer.clock.sleep_until(due.at))
    try:
        done, _ = await asyncio.wait({read, drain, expiry}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in (read, drain, expiry):
            if not task.done():
                task.cancel()
    if read in done:
        message = read.result()
        if message is grpc.aio.EOF:
            if context.cancelled():  # a cancel can end the read as an end of stream: it is still a cancel
                raise asyncio.CancelledError
            return None
        if isinstance(message, MalformedRequest):
            raise invalid(
                f"a message is not a valid {pb.StreamPosesRequest.DESCRIPTOR.full_name} protobuf message "
                f"({message.error}): build it with the stubs of proto/pose/v1/pose_service.proto"
            )
        timer.arrived()  # a frame that came after the bound ends the session, whichever the loop saw first
        return message
    if drain in done:
        raise ServiceError(ErrorKind.UNAVAILABLE, "the server is shutting down: start a new session on another replica")
    raise due.error


def _call_id(context: grpc.aio.ServicerContext) -> str:
    """The call's request id (the caller's x-request-id, or a new one), set in its trailing metadata."""
    metadata = {k: v for k, v in (context.invocation_metadata() or ()) if isinstance(v, str)}
    rid = request_id(metadata.get(REQUEST_ID_HEADER))
    context.set_trailing_metadata(((REQUEST_ID_HEADER, rid),))
    return rid


async def _abort(context: grpc.aio.ServicerContext, rid: str, error: ServiceError) -> NoReturn:
    """Ends the call with the error's status, the request id and any Retry-After in its trailing metadata."""
    trailers: tuple[tuple[str, str], ...] = ((REQUEST_ID_HEADER, rid),)
    if error.retry_after_s is not None:
        trailers += (("retry-after", str(error.retry_after_s)),)
    context.set_trailing_metadata(trailers)
    await context.abort(error.kind.grpc_code, error.message)
    raise AssertionError("unreachable: abort raises")


class PoseServicer(pb_grpc.PoseServiceServicer):
    def __init__(self, engine: PoseEngine, sessions: SessionSlots | None = None) -> None:
        self.engine = engine
        s = engine.settings
        self.sessions = sessions or SessionSlots(s.stream_max_sessions, engine.metrics, s.retry_after_s)

    async def EstimatePoses(  # noqa: N802 (the RPC's name)
        self, request: pb.EstimatePosesRequest, context: grpc.aio.ServicerContext
    ) -> pb.EstimatePosesResponse:
        started = time.monotonic()
        rid = _call_id(context)
        answer, error, code = None, None, "OK"
        try:
            answer = await self.engine.estimate(decode_request(request, rid, context.time_remaining(), started))
            return encode_answer(answer, self.engine.info)
        except ServiceError as failure:
            error, code = failure, failure.kind.grpc_code.name
        except asyncio.CancelledError:
            code = "CANCELLED"
            raise
        except Exception as failure:
            log.exception("unexpected error in EstimatePoses")
            error = ServiceError(ErrorKind.INTERNAL, f"internal error ({type(failure).__name__}); retry the call")
            code = "INTERNAL"
        finally:
            record_request(self.engine.metrics, "grpc", rid, code, started, answer=answer, error=error)
        assert error is not None
        await _abort(context, rid, error)
        raise AssertionError("unreachable: abort raises")

    async def StreamPoses(  # noqa: N802 (the RPC's name)
        self, requests: object, context: grpc.aio.ServicerContext
    ) -> None:
        """A capture session (service/sessions.py): one answer per frame, in order, until the client ends the stream
        (OK) or a fault of the session ends it (its error status). Reads with context.read(), writes with
        context.write(); `requests` is unused."""
        started = time.monotonic()
        rid = _call_id(context)
        engine, error, code, opened = self.engine, None, "OK", False
        stream = CaptureStream(engine)
        try:
            self._check_available()
            with self.sessions.open(stream):
                opened = True
                await self._serve_session(stream, context, rid)
        except ServiceError as failure:
            error, code = failure, failure.kind.grpc_code.name
        except asyncio.CancelledError:
            code = "CANCELLED"
            raise
        except Exception as failure:
            log.exception("unexpected error in StreamPoses")
            error = ServiceError(ErrorKind.INTERNAL, f"internal error ({type(failure).__name__}); retry the session")
            code = "INTERNAL"
        finally:
            if opened:
                engine.metrics.session_ended(code, stream.frame_count)
            log_request(
                {
                    "request_id": rid,
                    "transport": "grpc-stream",
                    "code": code,
                    "frames": stream.frame_count,
                    "rejected_frames": stream.rejected,
                    "geometry": stream.geometry,
                    **({"error": error.message} if error is not None else {}),
                    "total_s": round(time.monotonic() - started, 6),
                }
            )
        if error is not None:
            await _abort(context, rid, error)

    def _check_available(self) -> None:
        """UNAVAILABLE while warming up or draining, counted as a refused session."""
        try:
            self.engine.check_available()
        except ServiceError:
            self.engine.metrics.session_refused("unavailable")
            raise

    async def _serve_session(self, stream: CaptureStream, context: grpc.aio.ServicerContext, rid: str) -> None:
        """One answer per frame, in order, until the client ends the stream; a ServiceError ends it earlier."""
        engine = self.engine
        encoder = StreamEncoder(rid, engine.info)
        timer = SessionTimer(SessionLimits.from_settings(engine.settings), self.sessions.clock)
        while (message := await next_frame(context, timer, self.sessions.closing)) is not None:
            received = time.monotonic()
            if not stream.configured:
                stream.configure(message.top_k or None, message.geometry)
            result = await stream.add(decode_frame(message, received))
            # Before the write: a client that has read the answer must find the idle timer already restarted (a
            # test that then moves a held clock would otherwise see the restart after its move, and wait forever).
            timer.answered()
            await context.write(encoder.response(result))
            engine.metrics.observe_frame(result.status.value, time.monotonic() - received)


class Health:
    """grpc.health.v1 statuses of the server ("") and of pose.v1.PoseService, following readiness."""

    def __init__(self) -> None:
        self.servicer = HealthServicer()

    async def set_serving(self, serving: bool) -> None:
        status = health_pb2.HealthCheckResponse.SERVING if serving else health_pb2.HealthCheckResponse.NOT_SERVING
        for name in ("", SERVICE_NAME):
            await self.servicer.set(name, status)


def build_grpc_server(
    engine: PoseEngine, settings: ServiceSettings, health: Health, sessions: SessionSlots | None = None
) -> grpc.aio.Server:
    """`sessions`: the capture sessions' slots (the server closes them when it drains); made here when None."""
    guard = GuardInterceptor(
        ApiKeys.from_settings(settings),
        # Bytes that are not a request message: INVALID_ARGUMENT, not gRPC's own INTERNAL.
        tolerant_methods={
            f"/{SERVICE_NAME}/EstimatePoses": pb.EstimatePosesRequest.DESCRIPTOR.full_name,
            f"/{SERVICE_NAME}/StreamPoses": pb.StreamPosesRequest.DESCRIPTOR.full_name,
        },
        on_reject=lambda method: engine.metrics.observe_rejected("grpc", "unauthenticated"),
    )
    clock = MessageClockInterceptor(
        settings.upload_timeout_s, on_timeout=lambda method: engine.metrics.observe_rejected("grpc", "upload_timeout")
    )
    server = grpc.aio.server(
        interceptors=[clock, guard],  # the clock outermost: it reads the message for whatever the guard returns
        options=[
            # gRPC's default of 4 MiB is too small for 10 photos: the request limit is deliberate.
            ("grpc.max_receive_message_length", settings.max_request_bytes),
            ("grpc.max_send_message_length", 64 * 1024 * 1024),
            # Without this a second server binds the same port silently and steals half the calls.
            ("grpc.so_reuseport", 0),
            # Idle connections are closed (GOAWAY; clients reconnect on their next call).
            ("grpc.max_connection_idle_ms", int(settings.grpc_idle_timeout_s * 1000)),
            *cap_options(settings),
        ],
    )
    pb_grpc.add_PoseServiceServicer_to_server(PoseServicer(engine, sessions), server)
    health_pb2_grpc.add_HealthServicer_to_server(health.servicer, server)
    names = (SERVICE_NAME, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name, reflection.SERVICE_NAME)
    reflection.enable_server_reflection(names, server)
    return server

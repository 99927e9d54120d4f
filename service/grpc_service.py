"""The gRPC transport: pose.v1.PoseService over grpc.aio, plus grpc.health.v1 and server reflection.

The servicer decodes the request into a PoseQuery and encodes the PoseAnswer (or the ServiceError)
back; the call's deadline becomes the query's timeout, and a cancelled call cancels its work.
"""

from __future__ import annotations

import asyncio
import logging
import time

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_health.v1._async import HealthServicer
from grpc_reflection.v1alpha import reflection

from model.modes import Modes, set_confidence
from service.engine import ModelInfo, PoseAnswer, PoseEngine, PoseQuery
from service.errors import ErrorKind, ServiceError
from service.grpc_limits import MessageClockInterceptor, cap_options
from service.grpc_stubs import pose_service_pb2 as pb
from service.grpc_stubs import pose_service_pb2_grpc as pb_grpc
from service.observe import REQUEST_ID_HEADER, record_request, request_id
from service.security import ApiKeys, GuardInterceptor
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


def encode_answer(answer: PoseAnswer, info: ModelInfo) -> pb.EstimatePosesResponse:
    images = []
    for index, image in enumerate(answer.images):
        hypotheses = [
            pb.Hypothesis(
                rotation=image.rotations[k].reshape(9).tolist(),
                quaternion_xyzw=image.quaternions[k].tolist(),
                translation=image.translations[k].tolist(),
                probability=_unit(float(image.probabilities[k])),
            )
            for k in range(len(image.probabilities))
        ]
        images.append(
            pb.ImagePoses(
                index=index,
                hypotheses=hypotheses,
                geometry_inliers=image.geometry_inliers,
                modes=encode_modes(image.modes),
                mass_within_15deg=_unit(image.mass_within_15deg),
                symmetric=image.symmetric,
            )
        )
    t = answer.timing
    return pb.EstimatePosesResponse(
        request_id=answer.request_id,
        images=images,
        confidence=_unit(set_confidence([image.mass_within_15deg for image in answer.images])),
        model=pb.ModelInfo(
            name=info.name, version=info.version, preset=info.preset, camera_convention=info.camera_convention
        ),
        timing=pb.Timing(
            queue_seconds=t.queue_s,
            preprocess_seconds=t.preprocess_s,
            inference_seconds=t.inference_s,
            total_seconds=t.total_s,
        ),
    )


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


class PoseServicer(pb_grpc.PoseServiceServicer):
    def __init__(self, engine: PoseEngine) -> None:
        self.engine = engine

    async def EstimatePoses(  # noqa: N802 (the RPC's name)
        self, request: pb.EstimatePosesRequest, context: grpc.aio.ServicerContext
    ) -> pb.EstimatePosesResponse:
        started = time.monotonic()
        metadata = {k: v for k, v in (context.invocation_metadata() or ()) if isinstance(v, str)}
        rid = request_id(metadata.get(REQUEST_ID_HEADER))
        context.set_trailing_metadata(((REQUEST_ID_HEADER, rid),))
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
        trailers: tuple[tuple[str, str], ...] = ((REQUEST_ID_HEADER, rid),)
        if error.retry_after_s is not None:
            trailers += (("retry-after", str(error.retry_after_s)),)
        context.set_trailing_metadata(trailers)
        await context.abort(error.kind.grpc_code, error.message)
        raise AssertionError("unreachable: abort raises")


class Health:
    """grpc.health.v1 statuses of the server ("") and of pose.v1.PoseService, following readiness."""

    def __init__(self) -> None:
        self.servicer = HealthServicer()

    async def set_serving(self, serving: bool) -> None:
        status = health_pb2.HealthCheckResponse.SERVING if serving else health_pb2.HealthCheckResponse.NOT_SERVING
        for name in ("", SERVICE_NAME):
            await self.servicer.set(name, status)


def build_grpc_server(engine: PoseEngine, settings: ServiceSettings, health: Health) -> grpc.aio.Server:
    guard = GuardInterceptor(
        ApiKeys.from_settings(settings),
        # Bytes that are not an EstimatePosesRequest: INVALID_ARGUMENT, not gRPC's own INTERNAL.
        tolerant_methods={f"/{SERVICE_NAME}/EstimatePoses": pb.EstimatePosesRequest.DESCRIPTOR.full_name},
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
    pb_grpc.add_PoseServiceServicer_to_server(PoseServicer(engine), server)
    health_pb2_grpc.add_HealthServicer_to_server(health.servicer, server)
    names = (SERVICE_NAME, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name, reflection.SERVICE_NAME)
    reflection.enable_server_reflection(names, server)
    return server

"""gRPC transport of the client: pose.v1.PoseService/EstimatePoses and grpc.health.v1, sync and async."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from service.client.inputs import ImageInput, Request, bad_input, build_request
from service.client.results import PoseEstimate, PoseServiceError, from_proto
from service.grpc_stubs import pose_service_pb2 as pb
from service.grpc_stubs import pose_service_pb2_grpc as pb_grpc

DEFAULT_TARGET = "127.0.0.1:50051"
_SERVICE = "pose.v1.PoseService"
# Ten 10 MiB photos must fit a message; gRPC's default 4 MiB does not.
_OPTIONS = [("grpc.max_send_message_length", 128 * 1024 * 1024), ("grpc.max_receive_message_length", 64 * 1024 * 1024)]
# gRPC status -> the service's JSON error codes, so callers handle one vocabulary for both transports.
_CODES = {
    "INVALID_ARGUMENT": "invalid_argument",
    "RESOURCE_EXHAUSTED": "overloaded",
    "UNAVAILABLE": "unavailable",
    "DEADLINE_EXCEEDED": "deadline_exceeded",
    "INTERNAL": "internal",
    "CANCELLED": "cancelled",
    "UNAUTHENTICATED": "unauthenticated",
    "PERMISSION_DENIED": "permission_denied",
}


def _target(target: str) -> str:
    target = target.strip()
    if target.startswith(("http://", "https://")) or not target:
        raise bad_input(f"the gRPC target is host:port (e.g. {DEFAULT_TARGET}), not {target!r}")
    return target


def _message(request: Request) -> pb.EstimatePosesRequest:
    boxes = request.boxes or [None] * len(request.images)
    items = [
        pb.InputImage(data=data)
        if box is None
        else pb.InputImage(data=data, box=pb.Box(x0=box[0], y0=box[1], x1=box[2], y1=box[3]))
        for data, box in zip(request.images, boxes, strict=True)
    ]
    return pb.EstimatePosesRequest(images=items, top_k=request.top_k or 0, geometry=request.geometry)


def _metadata(base: Mapping[str, str], request_id: str | None) -> list[tuple[str, str]]:
    metadata = [(k.lower(), v) for k, v in base.items()]
    if request_id:
        metadata.append(("x-request-id", request_id))
    return metadata


def _error(error: grpc.RpcError, target: str) -> PoseServiceError:
    status = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
    details = (error.details() if hasattr(error, "details") else "") or ""
    trailers = dict(error.trailing_metadata() or ()) if hasattr(error, "trailing_metadata") else {}
    name = status.name if status is not None else "UNKNOWN"
    code = _CODES.get(name, name.lower())
    if name == "UNAVAILABLE" and ("connect" in details.lower() or "dns" in details.lower()):
        code, details = "connection", f"cannot reach the pose service at {target}: {details}"
    retry = trailers.get("retry-after")
    return PoseServiceError(
        code,
        details,
        status=name,
        request_id=str(trailers.get("x-request-id", "")),
        retry_after_s=float(retry) if retry else None,
    )


def _check_timeout(timeout_s: float | None) -> None:
    if timeout_s is not None and timeout_s <= 0:
        raise bad_input(f"timeout must be > 0 seconds, got {timeout_s}")


class GrpcClient:
    """Synchronous gRPC client: `with GrpcClient("host:50051") as client: client.estimate(["a.jpg", "b.jpg"])`.

    credentials: grpc.ssl_channel_credentials(...) for a TLS server; metadata: e.g. an API key header.
    """

    transport = "grpc"

    def __init__(
        self,
        target: str = DEFAULT_TARGET,
        timeout_s: float = 60.0,
        metadata: Mapping[str, str] | None = None,
        credentials: grpc.ChannelCredentials | None = None,
    ) -> None:
        self.target = _target(target)
        self.timeout_s = timeout_s
        self._metadata = dict(metadata or {})
        if credentials is None:
            self._channel = grpc.insecure_channel(self.target, options=_OPTIONS)
        else:
            self._channel = grpc.secure_channel(self.target, credentials, options=_OPTIONS)
        self._stub = pb_grpc.PoseServiceStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    def estimate(
        self,
        images: Sequence[ImageInput],
        boxes: Any = None,
        top_k: int | None = None,
        timeout_s: float | None = None,
        request_id: str | None = None,
        geometry: bool = False,
    ) -> PoseEstimate:
        request = build_request(images, boxes, top_k, geometry)
        _check_timeout(timeout_s)
        try:
            answer = self._stub.EstimatePoses(
                _message(request),
                timeout=timeout_s or self.timeout_s,
                metadata=_metadata(self._metadata, request_id),
            )
        except grpc.RpcError as error:
            raise _error(error, self.target) from error
        return from_proto(answer, request.names)

    def ready(self) -> bool:
        try:
            answer = self._health.Check(health_pb2.HealthCheckRequest(service=_SERVICE), timeout=5)
        except grpc.RpcError:
            return False
        return answer.status == health_pb2.HealthCheckResponse.SERVING

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> GrpcClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AsyncGrpcClient:
    """Asynchronous gRPC client (grpc.aio), the methods of `GrpcClient` as coroutines (`async with`)."""

    transport = "grpc"

    def __init__(
        self,
        target: str = DEFAULT_TARGET,
        timeout_s: float = 60.0,
        metadata: Mapping[str, str] | None = None,
        credentials: grpc.ChannelCredentials | None = None,
    ) -> None:
        self.target = _target(target)
        self.timeout_s = timeout_s
        self._metadata = dict(metadata or {})
        if credentials is None:
            self._channel = grpc.aio.insecure_channel(self.target, options=_OPTIONS)
        else:
            self._channel = grpc.aio.secure_channel(self.target, credentials, options=_OPTIONS)
        self._stub = pb_grpc.PoseServiceStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    async def estimate(
        self,
        images: Sequence[ImageInput],
        boxes: Any = None,
        top_k: int | None = None,
        timeout_s: float | None = None,
        request_id: str | None = None,
        geometry: bool = False,
    ) -> PoseEstimate:
        request = build_request(images, boxes, top_k, geometry)
        _check_timeout(timeout_s)
        try:
            answer = await self._stub.EstimatePoses(
                _message(request),
                timeout=timeout_s or self.timeout_s,
                metadata=_metadata(self._metadata, request_id),
            )
        except grpc.RpcError as error:
            raise _error(error, self.target) from error
        return from_proto(answer, request.names)

    async def ready(self) -> bool:
        try:
            answer = await self._health.Check(health_pb2.HealthCheckRequest(service=_SERVICE), timeout=5)
        except grpc.RpcError:
            return False
        return answer.status == health_pb2.HealthCheckResponse.SERVING

    async def close(self) -> None:
        await self._channel.close()

    async def __aenter__(self) -> AsyncGrpcClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

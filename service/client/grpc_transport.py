"""gRPC transport of the client: pose.v1.PoseService/EstimatePoses, StreamPoses (capture sessions) and
grpc.health.v1, sync and async."""

from __future__ import annotations

import collections
import math
from collections.abc import AsyncIterator, Iterable, Iterator, Mapping, Sequence
from typing import Any

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from service.client.frames import frames_of
from service.client.inputs import ImageInput, Request, bad_input, build_request
from service.client.results import PoseEstimate, PoseServiceError, StreamUpdate, from_proto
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


_FRAME_STATUSES = {
    pb.FRAME_STATUS_ADDED: "added",
    pb.FRAME_STATUS_NOT_REACHED: "not_reached",
    pb.FRAME_STATUS_REJECTED: "rejected",
}
Intrinsics = tuple[float, float, float, float]


def _intrinsics(value: Any) -> Intrinsics | None:
    if value is None:
        return None
    numbers = isinstance(value, list | tuple) and len(value) == 4
    numbers = numbers and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    if not numbers or not all(math.isfinite(v) for v in value) or value[0] <= 0 or value[1] <= 0:
        raise bad_input(f"intrinsics must be (fx, fy, cx, cy), finite pixels with fx, fy > 0, got {value!r}")
    fx, fy, cx, cy = (float(v) for v in value)
    return fx, fy, cx, cy


class _Session:
    """A capture session's client side: each frame's message (the options on the first), and each answer matched
    to its frame's name (the server answers every message, in order)."""

    def __init__(
        self, frames: Iterable[ImageInput] | Any, top_k: int | None, geometry: bool, intrinsics: Any, timeout_s: Any
    ) -> None:
        _check_timeout(timeout_s)
        self.timeout_s = timeout_s
        if top_k is not None and (isinstance(top_k, bool) or not isinstance(top_k, int) or top_k < 1):
            raise bad_input(f"top_k must be a positive integer, got {top_k!r}")
        if not isinstance(geometry, bool):
            raise bad_input(f"geometry must be True or False, got {geometry!r}")
        self.frames, self.top_k, self.geometry = frames, top_k, geometry
        self.intrinsics = _intrinsics(intrinsics)
        self.error: PoseServiceError | None = None  # a frame that could not be read: the stream ends there
        self._sent: collections.deque[str] = collections.deque()
        self._added: list[str] = []

    def start(self, stub: pb_grpc.PoseServiceStub, metadata: list[tuple[str, str]]) -> Any:
        """The call (sync or async, as the stub's channel), its messages read as gRPC sends them."""
        return stub.StreamPoses(self.messages(), timeout=self.timeout_s, metadata=metadata)

    def messages(self) -> Iterator[pb.StreamPosesRequest]:
        try:
            for index, (name, data) in enumerate(frames_of(self.frames)):
                message = pb.StreamPosesRequest(image=pb.InputImage(data=data))
                if index == 0:
                    message.top_k, message.geometry = self.top_k or 0, self.geometry
                if self.intrinsics is not None:
                    fx, fy, cx, cy = self.intrinsics
                    message.intrinsics.CopyFrom(pb.Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy))
                self._sent.append(name)
                yield message
        except PoseServiceError as error:
            self.error = error

    def update(self, response: pb.StreamPosesResponse) -> StreamUpdate:
        name = self._sent.popleft() if self._sent else f"frame{response.frame_index}"
        status = _FRAME_STATUSES.get(response.status, "unspecified")
        if status != "rejected":
            self._added.append(name)
        return StreamUpdate(
            frame_index=int(response.frame_index),
            name=name,
            status=status,
            message=response.status_message,
            frame_count=int(response.frame_count),
            changed_frames=[int(i) for i in response.changed_frames],
            estimate=from_proto(response.poses, self._added),
        )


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

    def stream(
        self,
        frames: Iterable[ImageInput] | Any,
        top_k: int | None = None,
        geometry: bool = False,
        intrinsics: Any = None,
        timeout_s: float | None = None,
        request_id: str | None = None,
    ) -> Iterator[StreamUpdate]:
        """A capture session (pose.v1.PoseService/StreamPoses): yields each frame's StreamUpdate as it is answered.

        frames: a folder of photos (sorted by name), a video file, or photo paths, bytes or PIL images in order,
        read as they are sent. intrinsics: (fx, fy, cx, cy) of every frame, pixels, for the matches. timeout_s: a
        deadline on the whole session (None: none; the server ends a session that sends no frame for its idle
        timeout). The last update's `estimate` holds the final poses of every frame added."""
        session = _Session(frames, top_k, geometry, intrinsics, timeout_s)
        call = session.start(self._stub, _metadata(self._metadata, request_id))
        try:
            for response in call:
                yield session.update(response)
        except grpc.RpcError as error:
            raise _error(error, self.target) from error
        finally:
            call.cancel()  # a caller that stops iterating ends the session (a no-op once it ended)
        if session.error is not None:
            raise session.error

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

    async def stream(
        self,
        frames: Iterable[ImageInput] | Any,
        top_k: int | None = None,
        geometry: bool = False,
        intrinsics: Any = None,
        timeout_s: float | None = None,
        request_id: str | None = None,
    ) -> AsyncIterator[StreamUpdate]:
        """`GrpcClient.stream` as an async generator (`async for update in client.stream(...)`); the frames are read
        on the event loop, one at a time as they are sent."""
        session = _Session(frames, top_k, geometry, intrinsics, timeout_s)
        call = session.start(self._stub, _metadata(self._metadata, request_id))
        try:
            async for response in call:
                yield session.update(response)
        except grpc.RpcError as error:
            raise _error(error, self.target) from error
        finally:
            call.cancel()
        if session.error is not None:
            raise session.error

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

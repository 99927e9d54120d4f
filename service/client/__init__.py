"""A Python client of the pose service: sync and async, REST and gRPC, one typed result.

    from service.client import RestClient, GrpcClient

    with RestClient("http://127.0.0.1:8000") as client:
        estimate = client.estimate(["front.jpg", "side.jpg"], top_k=3)
    for image in estimate.images:
        print(image.name, image.best.probability, image.best.camera_center)

`AsyncRestClient` and `AsyncGrpcClient` have the same methods as coroutines; `connect()` picks one.
Every failure is a `PoseServiceError` whose `code` is the service's error code (both transports).

A capture session (gRPC only) streams frames and gets every frame's poses after each one:

    with GrpcClient("127.0.0.1:50051") as client:
        for update in client.stream("walkaround/", geometry=True):   # a folder, a video, or photos in order
            print(update.frame_index, update.status, update.message)
    final = update.estimate
"""

from __future__ import annotations

from typing import Any

from service.client.grpc_transport import DEFAULT_TARGET, AsyncGrpcClient, GrpcClient
from service.client.rest import DEFAULT_URL, AsyncRestClient, RestClient
from service.client.results import (
    Hypothesis,
    ImageEstimate,
    Mode,
    ModelRef,
    PoseEstimate,
    PoseServiceError,
    StreamUpdate,
    Timing,
)

__all__ = [
    "DEFAULT_TARGET",
    "DEFAULT_URL",
    "AsyncGrpcClient",
    "AsyncRestClient",
    "GrpcClient",
    "Hypothesis",
    "ImageEstimate",
    "Mode",
    "ModelRef",
    "PoseEstimate",
    "PoseServiceError",
    "RestClient",
    "StreamUpdate",
    "Timing",
    "connect",
]


def connect(address: str | None = None, grpc: bool = False, asynchronous: bool = False, **options: Any) -> Any:
    """A client for `address` (a REST url, or a gRPC host:port when grpc=True), sync or async."""
    if grpc:
        kind = AsyncGrpcClient if asynchronous else GrpcClient
        return kind(address or DEFAULT_TARGET, **options)
    kind_rest = AsyncRestClient if asynchronous else RestClient
    return kind_rest(address or DEFAULT_URL, **options)

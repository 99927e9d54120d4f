"""The gRPC server's bounds on clients that are slow or many: a clock on each request message, and caps.

gRPC itself bounds a message's size, but not the time it takes to arrive: a call whose client sends
its request slowly (or sends half of it and stalls) is kept until the client's own deadline, and a
client sets none. Here the request message of every unary call must arrive within
`upload_timeout_s` of the call's start, else DEADLINE_EXCEEDED (REST's 408). The handler is served as
a streaming-request one, the same bytes on the wire, so that the message is read under a timeout.
Only unary calls (EstimatePoses, health Check) are clocked; the streams (reflection, health Watch) carry
small messages at their own pace, bounded by the caps.

Caps, in gRPC core: connections (`grpc.max_allowed_incoming_connections`; one past the cap is closed
as it is accepted, and its client sees UNAVAILABLE and retries) and calls in flight on one
connection (`grpc.max_concurrent_streams`, the HTTP/2 setting; a client queues calls beyond it).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

import grpc

from service.awaiting import within
from service.errors import ErrorKind, ServiceError
from service.grpc_interceptors import HandlerInterceptor
from service.settings import ServiceSettings


def cap_options(settings: ServiceSettings) -> list[tuple[str, int]]:
    """grpc.aio.server options for the connection and per-connection stream caps."""
    return [
        ("grpc.max_allowed_incoming_connections", settings.grpc_max_connections),
        ("grpc.max_concurrent_streams", settings.grpc_max_streams_per_connection),
    ]


async def _read_request(context: grpc.aio.ServicerContext, timeout_s: float, on_timeout: Callable[[], None]) -> Any:
    """The call's one request message, read within `timeout_s`; aborts the call otherwise."""
    try:
        request = await within(context.read(), timeout_s)
    except asyncio.TimeoutError:
        on_timeout()
        error = ServiceError(
            ErrorKind.REQUEST_TIMEOUT,
            f"the request message did not arrive within {timeout_s:g} s of the call's start: send it faster, "
            "or send smaller images",
        )
        await context.abort(error.kind.grpc_code, error.message)
    if request is grpc.aio.EOF:
        await context.abort(grpc.StatusCode.INVALID_ARGUMENT, "the call ended before its request message")
    return request


def _clocked(handler: grpc.RpcMethodHandler, timeout_s: float, on_timeout: Callable[[], None]) -> grpc.RpcMethodHandler:
    """A unary-unary `handler` as a stream-unary one that reads its request under the clock."""
    respond = handler.unary_unary

    async def unary(requests: Any, context: grpc.aio.ServicerContext) -> Any:
        return await respond(await _read_request(context, timeout_s, on_timeout), context)

    return grpc.stream_unary_rpc_method_handler(
        unary, request_deserializer=handler.request_deserializer, response_serializer=handler.response_serializer
    )


class MessageClockInterceptor(HandlerInterceptor):
    """Put first among the interceptors: it wraps the handler the others chose (their refusals included)."""

    def __init__(self, timeout_s: float, on_timeout: Callable[[str], None] | None = None) -> None:
        self.timeout_s = timeout_s
        self.on_timeout = on_timeout

    def wrap(self, handler: grpc.RpcMethodHandler, details: grpc.HandlerCallDetails) -> grpc.RpcMethodHandler:
        if handler.unary_unary is None:  # streams (reflection, health Watch) keep their own pace
            return handler
        method: str = details.method
        return _clocked(handler, self.timeout_s, lambda: self.on_timeout and self.on_timeout(method))

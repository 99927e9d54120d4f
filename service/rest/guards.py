"""What every REST request passes before any route sees it: the API key, the body limit, the upload clock.

An ASGI middleware, so a request without a valid key is answered 401 before a byte of its body is
read, a declared Content-Length over the limit 413 before reading, and a chunked body (no
Content-Length) 413 as soon as the bytes that arrived pass the limit. The body must arrive within
`upload_timeout_s` (slow-upload clients get 408); the routes' own readers stream what passes.
After such an early answer uvicorn reads and discards whatever still arrives, so the client gets to
read the answer (a lingering close), until the server's header clock (`http_header_timeout_s`)
closes the connection: the discarded remainder costs bandwidth for a bounded time, never memory.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.errors import ErrorKind, ServiceError, bad_request, too_large
from service.rest.errors import error_response
from service.security import ApiKeys

Reject = Callable[[str], None]


class GuardMiddleware:
    """Runs inside RequestIdMiddleware (it reads the request id from the scope's state)."""

    def __init__(
        self,
        app: ASGIApp,
        keys: ApiKeys,
        max_body_bytes: int,
        upload_timeout_s: float,
        on_reject: Reject | None = None,
    ) -> None:
        self.app = app
        self.keys = keys
        self.max_body_bytes = max_body_bytes
        self.upload_timeout_s = upload_timeout_s
        self.on_reject = on_reject

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers") or []}
        try:
            if not self.keys.path_exempt(scope["path"]):
                self.keys.check(headers)
            self._check_declared_length(headers.get("content-length"))
        except ServiceError as error:
            await self._refuse(error, scope, receive, send)
            return
        await self.app(scope, self._guarded(receive), send)

    def _check_declared_length(self, value: str | None) -> None:
        if value is None:
            return
        try:
            declared = int(value)
        except ValueError as error:
            raise bad_request(f"Content-Length {value!r} is not a number") from error
        if declared > self.max_body_bytes:
            raise too_large(
                f"the request body has {declared} bytes, over the limit of {self.max_body_bytes}: send smaller images"
            )

    def _guarded(self, receive: Receive) -> Receive:
        """`receive` that counts body bytes and enforces the upload deadline, until the body is complete."""
        deadline = time.monotonic() + self.upload_timeout_s
        received = 0
        complete = False

        async def guarded_receive() -> Message:
            nonlocal received, complete
            if complete:  # after the body only a disconnect can arrive: no clock, no count
                return await receive()
            try:
                message = await asyncio.wait_for(receive(), max(0.0, deadline - time.monotonic()))
            except asyncio.TimeoutError:
                self._rejected("upload_timeout")
                raise ServiceError(
                    ErrorKind.REQUEST_TIMEOUT,
                    f"the request body did not arrive within {self.upload_timeout_s:g} s "
                    f"({received} bytes came): send it faster, or send smaller images",
                ) from None
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body_bytes:
                    self._rejected("body_too_large")
                    raise too_large(
                        f"the request body is over the limit of {self.max_body_bytes} bytes: send smaller images"
                    )
                complete = not message.get("more_body", False)
            else:
                complete = True
            return message

        return guarded_receive

    def _rejected(self, reason: str) -> None:
        if self.on_reject is not None:
            self.on_reject(reason)

    async def _refuse(self, error: ServiceError, scope: Scope, receive: Receive, send: Send) -> None:
        self._rejected({401: "unauthenticated", 413: "body_too_large"}.get(error.kind.http_status, "bad_request"))
        rid = scope.get("state", {}).get("request_id", "")
        response = error_response(error, rid)
        if error.kind is ErrorKind.UNAUTHENTICATED:
            response.headers["WWW-Authenticate"] = 'Bearer realm="aden"'
        await response(scope, receive, send)

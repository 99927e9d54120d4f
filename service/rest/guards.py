"""What every REST request passes before any route sees it: the API key, the body limit, the upload clock.

An ASGI middleware, so a request without a valid key is answered 401 before a byte of its body is
read, a declared Content-Length over the limit 413 before reading, and a chunked body (no
Content-Length) 413 as soon as the bytes that arrived pass the limit. The body must arrive within
`upload_timeout_s` (slow-upload clients get 408); the routes' own readers stream what passes.
Any answer that starts before the request's body has arrived (these, and a 429 or 415 given before
reading) says `Connection: close`: the connection then lingers, reading and dropping the rest of the
body within bounds, so that a client which sends its whole body before reading gets to read the
answer (service/rest/connection.py).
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
        body = _Body(headers)
        send = _closing_early(send, body)
        try:
            if not self.keys.path_exempt(scope["path"]):
                self.keys.check(headers)
            self._check_declared_length(headers.get("content-length"))
        except ServiceError as error:
            await self._refuse(error, scope, receive, send)
            return
        await self.app(scope, self._guarded(receive, body), send)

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

    def _guarded(self, receive: Receive, body: _Body) -> Receive:
        """`receive` that counts body bytes and enforces the upload deadline, until the body is complete."""
        deadline = time.monotonic() + self.upload_timeout_s
        received = 0

        async def guarded_receive() -> Message:
            nonlocal received
            if body.complete:  # after the body only a disconnect can arrive: no clock, no count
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
                body.complete = not message.get("more_body", False)
            else:
                body.complete = True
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


class _Body:
    """Whether the request's body has arrived whole (a request without one has)."""

    def __init__(self, headers: dict[str, str]) -> None:
        self.complete = headers.get("content-length", "0").strip() == "0" and "transfer-encoding" not in headers


def _closing_early(send: Send, body: _Body) -> Send:
    """`send` that adds `Connection: close` to an answer started before the body arrived whole."""

    async def closing_send(message: Message) -> None:
        if message["type"] == "http.response.start" and not body.complete:
            headers = list(message.get("headers", []))
            if not any(k.lower() == b"connection" for k, _ in headers):
                message = {**message, "headers": [*headers, (b"connection", b"close")]}
        await send(message)

    return closing_send

"""One HTTP connection: uvicorn's h11 protocol, plus a clock on each request's headers and a lingering close.

Header clock: uvicorn's keep-alive timeout only runs between requests, so a connection that never
sends a request, or sends half its headers (slowloris), would be kept forever. Here every connection
must complete a request's headers within `header_timeout_s` of opening, or of its last answer.

Lingering close (nginx's `lingering_close`): an answer sent while the client is still sending its body
(a 413, 401, 400, 429 before the body was read) ends in `Connection: close` (service/rest/guards.py).
Closing the socket then, with the client's bytes still arriving, makes the kernel reset the connection,
and a client that writes its whole body before reading (urllib, requests) sees the reset, not the
answer. So the close waits: the rest of the body is read and dropped until the client closes, or
`linger_bytes` were dropped, or `linger_s` passed, or nothing came for LINGER_IDLE_S. Dropped bytes
cost bandwidth for a bounded time, never memory.
"""

from __future__ import annotations

import asyncio
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

LINGER_IDLE_S = 5.0  # nginx's lingering_timeout: a client that stopped sending is not waited for longer


class _LingeringTransport:
    """The transport as uvicorn sees it: its close() lingers while the client is still sending a body."""

    def __init__(self, transport: asyncio.Transport, protocol: ConnectionProtocol) -> None:
        self._transport = transport
        self._protocol = protocol

    def __getattr__(self, name: str) -> Any:
        return getattr(self._transport, name)

    def close(self) -> None:
        self._protocol.close_or_linger()

    def is_closing(self) -> bool:
        return self._protocol.lingering or self._transport.is_closing()


class ConnectionProtocol(H11Protocol):
    """Configured by `http_protocol`, which sets the three bounds as class attributes."""

    header_timeout_s: float
    linger_s: float
    linger_bytes: int

    _header_clock: asyncio.TimerHandle | None = None
    _linger_clock: asyncio.TimerHandle | None = None
    lingering = False

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        self._raw = transport
        super().connection_made(_LingeringTransport(transport, self))  # type: ignore[arg-type]
        self._start_header_clock()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.lingering:
            self._start_header_clock()

    def data_received(self, data: bytes) -> None:
        if not self.lingering:
            super().data_received(data)
            return
        self._dropped += len(data)
        self._last_data = self.loop.time()
        if self._dropped > self.linger_bytes:
            self._close_now()

    def connection_lost(self, exc: Exception | None) -> None:
        for clock in (self._header_clock, self._linger_clock):
            if clock is not None:
                clock.cancel()
        super().connection_lost(exc)

    # The header clock.
    def _start_header_clock(self) -> None:
        if self._header_clock is not None:
            self._header_clock.cancel()
        waiting_for = self.cycle  # the cycle answered last (None: a new connection)
        self._header_clock = self.loop.call_later(self.header_timeout_s, self._headers_overdue, waiting_for)

    def _headers_overdue(self, waiting_for: object) -> None:
        if self.cycle is waiting_for and not self.transport.is_closing():  # no new request began
            self.transport.close()

    # The lingering close.
    def close_or_linger(self) -> None:
        if self.lingering or self._raw.is_closing():  # a second close (the server stops): now
            self._close_now()
            return
        if self.conn.their_state is not h11.SEND_BODY or self.linger_s <= 0 or self.linger_bytes <= 0:
            self._raw.close()  # nothing more is coming: the kernel has nothing unread to reset for
            return
        self.lingering = True
        if self._header_clock is not None:
            self._header_clock.cancel()
        self._dropped = 0
        self._started = self._last_data = self.loop.time()
        if self._raw.can_write_eof():  # plain TCP: the client sees the answer end (TLS cannot half-close)
            self._raw.write_eof()
        self._raw.resume_reading()  # uvicorn pauses reading while a body waits for the app
        self._linger_clock = self.loop.call_later(min(LINGER_IDLE_S, self.linger_s), self._linger_check)

    def _linger_check(self) -> None:
        now = self.loop.time()
        end = min(self._started + self.linger_s, self._last_data + LINGER_IDLE_S)
        if now >= end:
            self._close_now()
        else:
            self._linger_clock = self.loop.call_later(end - now, self._linger_check)

    def _close_now(self) -> None:
        if self._linger_clock is not None:
            self._linger_clock.cancel()
        self._raw.close()


def http_protocol(header_timeout_s: float, linger_s: float, linger_bytes: int) -> type[ConnectionProtocol]:
    """The protocol class uvicorn.Config(http=...) takes, with these bounds."""
    bounds = {"header_timeout_s": header_timeout_s, "linger_s": linger_s, "linger_bytes": linger_bytes}
    return type("BoundedConnectionProtocol", (ConnectionProtocol,), bounds)

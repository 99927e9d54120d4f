"""How long a capture session (gRPC StreamPoses) may hold its slot: three bounds on when its next frame is due.

- idle: the next frame within `idle_s` of the stream's start, then of each answer (ADEN_STREAM_IDLE_TIMEOUT_S);
- rate: after its first frame, at least `rate_min_frames` frames in every `rate_window_s` (ADEN_STREAM_RATE_*), so
  that a client dripping one frame just inside the idle timeout cannot restart it for ever;
- length: the whole session within `max_session_s` of the stream's start (ADEN_STREAM_MAX_SESSION_S).

Whichever comes first ends a session that has not sent its next frame by then, with DEADLINE_EXCEEDED and a
message naming the bound. A frame is judged by the clock when it arrives, not by which of it and the timer the event
loop sees first, so a test that holds the clock (SessionClock) decides the outcome. Every message counts as a frame
(a rejected one too: it cost the server a decode; the rejected-frame limit bounds those).
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

from service.errors import ErrorKind, ServiceError
from service.settings import ServiceSettings


class SessionClock(Protocol):
    """The time the session bounds are measured in (seconds, monotonic)."""

    def now(self) -> float: ...

    async def sleep_until(self, when: float) -> None: ...


class MonotonicClock:
    """The server's clock: time.monotonic, slept on the event loop."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, when: float) -> None:
        await asyncio.sleep(max(0.0, when - self.now()))


@dataclass(frozen=True)
class SessionLimits:
    idle_s: float
    rate_window_s: float
    rate_min_frames: int
    max_session_s: float

    @classmethod
    def from_settings(cls, settings: ServiceSettings) -> SessionLimits:
        return cls(
            settings.stream_idle_timeout_s,
            settings.stream_rate_window_s,
            settings.stream_rate_min_frames,
            settings.stream_max_session_s,
        )


@dataclass(frozen=True)
class Due:
    """When the next frame is due, and the error that ends the session if it is not there by then."""

    at: float
    error: ServiceError


def _deadline(message: str) -> ServiceError:
    return ServiceError(ErrorKind.DEADLINE_EXCEEDED, message)


class SessionTimer:
    """One session's bounds, from its start (construction) to its end."""

    def __init__(self, limits: SessionLimits, clock: SessionClock) -> None:
        self.limits = limits
        self.clock = clock
        self.started = clock.now()
        self._answered = self.started  # the idle timer runs from the start, then from each answer
        self._arrivals: deque[float] = deque(maxlen=limits.rate_min_frames)  # the last K frames' arrivals

    def due(self) -> Due:
        """The earliest of the three bounds on the next frame."""
        limits = self.limits
        bounds = [
            Due(
                self._answered + limits.idle_s,
                _deadline(
                    f"no frame arrived within {limits.idle_s:g} s (ADEN_STREAM_IDLE_TIMEOUT_S): the session ended and "
                    "its frames were dropped; start a new session, and send frames without long pauses"
                ),
            ),
            Due(
                self.started + limits.max_session_s,
                _deadline(
                    f"the session reached its limit of {limits.max_session_s:g} s (ADEN_STREAM_MAX_SESSION_S) and "
                    "ended: start a new session for the frames that follow"
                ),
            ),
        ]
        if self._arrivals:  # after the first frame: the K-th frame after the oldest of the last K is due W later
            bounds.append(
                Due(
                    self._arrivals[0] + limits.rate_window_s,
                    _deadline(
                        f"the session sent fewer than {limits.rate_min_frames} frames in {limits.rate_window_s:g} s, "
                        "below the slowest rate a session may stream at (ADEN_STREAM_RATE_MIN_FRAMES frames every "
                        "ADEN_STREAM_RATE_WINDOW_S seconds), and ended: send the frames of a capture as they are "
                        "taken, and start a new session after a pause"
                    ),
                )
            )
        return min(bounds, key=lambda bound: bound.at)

    def arrived(self) -> None:
        """A frame arrived now: the bound's error when it came too late, else it counts toward the rate."""
        due = self.due()
        now = self.clock.now()
        if now >= due.at:
            raise due.error
        self._arrivals.append(now)

    def answered(self) -> None:
        """The frame was answered: the idle timer starts again."""
        self._answered = self.clock.now()

"""Capture sessions (issue 30): the frames of a walk-around arrive one at a time (gRPC StreamPoses), and after each
frame the service answers with the poses of every frame so far, relative to the first.

Per frame, in the engine's decode pool: the model's crop (service/decoding.py, as a request's photos) and, with
geometry on, the frame's SIFT features at the session's bounds (service/geometry.py: session_features). Then, side
by side: the model on the set [frame 0, this frame] through the engine's batcher (all M hypotheses kept), and, with
geometry, the frame added to the session's CaptureSession (model/multiview/capture_session.py: matched with a few
earlier frames, every rotation re-averaged; CPU work, in the decode pool, one add at a time since a session's
frames are handled in order). Each frame's answer is model/multiview/frame_answers.py's: the averaged rotation among
the model's hypotheses where the matches reach the frame, the model's alone elsewhere; with geometry off the
model's answer for [frame 0, frame i]. Frame 0 is the reference pose.

A frame's answer costs tens of milliseconds (the modes over M + 1 hypotheses), so after each frame only the answers
whose inputs changed are computed again: the new frame's, and those of frames whose averaged rotation moved by
more than 1 degree from the one their answer was computed with, whose support changed, or that the matches reached
or lost. Every other answer stands, within 1 degree of the current solution.

A bad frame (empty, too large, undecodable, smaller than the minimum, a byte-for-byte duplicate of the last frame
added, intrinsics that do not fit it) is rejected and the session goes on; faults of the session itself (too many
frames, the engine's deadline or overload) are ServiceErrors that end it. A failure inside the geometry (OpenCV,
poselib, scipy) is neither: the frame is added without its matches, answered by the model alone, and says so
(service/geometry.py: features_or_none, add_or_skip).

The transport (service/grpc_service.py) reads the frames, encodes the answers and holds a slot of `SessionSlots`
for the session's life; service/session_time.py bounds how long it may hold it.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import re
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from model.modes import set_confidence
from model.multiview.frame_answers import FrameAnswer, frame_answer
from model.multiview.so3 import angle_deg
from model.multiview.support import FrameSupport
from model.postprocess import ImagePoses, reference_poses
from model.two_view.settings import MIN_INLIERS
from service.awaiting import within
from service.decoding import PhotoBox, prepare_image
from service.engine import PoseEngine, Timing, drop_jobs, first_k
from service.errors import ErrorKind, ServiceError, invalid
from service.geometry import add_or_skip, features_or_none
from service.metrics import Metrics
from service.session_time import MonotonicClock, SessionClock

if TYPE_CHECKING:
    from model.multiview.capture_session import CaptureSession, FrameUpdate

MOVED_DEG = 1.0  # a frame's top rotation "changed" beyond this; answers are recomputed beyond it too

Intrinsics = tuple[float, float, float, float]  # fx, fy, cx, cy in pixels of the frame as displayed


class FrameStatus(enum.Enum):
    """What became of a frame (the metric's label; gRPC's FrameStatus)."""

    ADDED = "added"
    NOT_REACHED = "not_reached"  # added, but the matches do not connect it to frame 0 (geometry on)
    REJECTED = "rejected"  # not added; the session goes on


@dataclass(frozen=True)
class Frame:
    """One frame as it arrived: its bytes, optional box (pixels) and intrinsics, and its arrival time."""

    data: bytes
    box: Sequence[float] | None = None
    intrinsics: Intrinsics | None = None
    received: float = field(default_factory=time.monotonic)


@dataclass
class FrameResult:
    """The answer to one frame: every frame's poses, and what this frame changed."""

    index: int  # the index the frame got, or would have got when rejected
    status: FrameStatus
    message: str
    answers: list[ImagePoses]  # every frame added so far, frame 0 first
    reached: list[bool] | None  # with geometry: whether the matches connect each frame to frame 0
    changed: list[int]  # frames whose top rotation moved by more than 1 degree, the new frame included
    recomputed: list[int]  # frames whose answer is new with this frame (what a transport encodes again)
    confidence: float
    timing: Timing
    boxes: list[PhotoBox] = field(default_factory=list)  # every frame added so far: the box its crop was drawn around


class SessionSlots:
    """The server's open capture sessions: at most `limit` at once; `closing` ends the open ones (the drain).
    `clock`: what the sessions' time bounds are measured by (service/session_time.py; a test may hold it)."""

    def __init__(self, limit: int, metrics: Metrics, retry_after_s: int = 1, clock: SessionClock | None = None) -> None:
        self.limit = limit
        self.metrics = metrics
        self.retry_after_s = retry_after_s
        self.clock: SessionClock = clock or MonotonicClock()
        self.active = 0
        self.closing = asyncio.Event()

    @contextlib.contextmanager
    def open(self, session: CaptureStream) -> Iterator[CaptureStream]:
        """Holds a slot while the block runs; OVERLOADED (RESOURCE_EXHAUSTED) when all are taken."""
        if self.active >= self.limit:
            self.metrics.session_refused("no_slot")
            raise ServiceError(
                ErrorKind.OVERLOADED,
                f"the server holds its limit of {self.limit} capture sessions at once (ADEN_STREAM_MAX_SESSIONS): "
                f"retry after {self.retry_after_s} s, or end a session first",
                retry_after_s=self.retry_after_s,
            )
        self.active += 1
        self.metrics.session_started()
        try:
            yield session
        finally:
            self.active -= 1
            self.metrics.session_released()

    def close(self) -> None:
        """The server drains: every open session ends once its current frame is answered."""
        self.closing.set()


class CaptureStream:
    """One session's frames and answers. `configure` once (the first message's options), then `add` each frame,
    one at a time."""

    def __init__(self, engine: PoseEngine) -> None:
        self.engine = engine
        self.top_k = 0
        self.geometry = False
        self.configured = False
        self.rejected = 0
        self.session: CaptureSession | None = None
        self._first: tuple[Any, Any] | None = None  # frame 0's crop and crop parameters
        self._last: bytes | None = None  # the last frame added, for the duplicate check
        self._adan: list[ImagePoses | None] = []  # each frame's model answer, all M hypotheses (frame 0: None)
        self._answers: list[ImagePoses] = []
        self._boxes: list[PhotoBox] = []  # each frame's box, as answered
        # What each answer was computed from (geometry on): the rotation (None: not reached) and the support.
        self._basis: list[np.ndarray | None] = []
        self._support: list[FrameSupport] = []
        self._reported: dict[int, np.ndarray] = {}  # each frame's top rotation as last answered (geometry on)

    @property
    def frame_count(self) -> int:
        return len(self._answers)

    def configure(self, top_k: int | None, geometry: bool) -> None:
        """The session's options, from its first message; INVALID_ARGUMENT for values no frame could use."""
        m = self.engine.info.num_hypotheses
        top_k = self.engine.settings.default_top_k if top_k is None else top_k
        if not 1 <= top_k <= m:
            raise invalid(f"top_k must be between 1 and M = {m} (the model's hypotheses per image), got {top_k}")
        if geometry and not self.engine.geometry_available:
            raise invalid("this server cannot compute geometry (OpenCV is not installed): send geometry false")
        self.top_k, self.geometry, self.configured = min(top_k, m), geometry, True
        if geometry:
            from model.multiview.capture_session import CaptureSession  # poselib and scipy: the serve extra

            self.session = CaptureSession()

    async def add(self, frame: Frame) -> FrameResult:
        """The session's answer after `frame`: added (or not reached), or rejected; a ServiceError ends it."""
        index, limit = self.frame_count, self.engine.settings.stream_max_frames
        if index >= limit:
            raise ServiceError(
                ErrorKind.OVERLOADED,
                f"the session holds its limit of {limit} frames (ADEN_STREAM_MAX_FRAMES) and ended there: start a "
                "new session for more frames",
            )
        if self.rejected >= limit:  # what a client that only sends bad frames may cost the server
            raise ServiceError(
                ErrorKind.OVERLOADED,
                f"the session sent {self.rejected} rejected frames, as many as its limit of {limit} frames "
                "(ADEN_STREAM_MAX_FRAMES), and ended there: check the frames' status messages",
            )
        refusal = self._refusal(frame, index)
        if refusal is not None:
            return self._rejected(index, refusal, frame, 0.0)
        with self.engine.admitted():
            return await self._add(frame, index)

    def _refusal(self, frame: Frame, index: int) -> str | None:
        """Why the frame is refused before it is decoded, or None."""
        limit = self.engine.settings.resolved_stream_max_frame_bytes()
        if not frame.data:
            return f"frame {index} is empty: send the encoded JPEG, PNG or WebP file"
        if len(frame.data) > limit:
            return (
                f"frame {index} has {len(frame.data)} bytes, over the limit of {limit} (ADEN_STREAM_MAX_FRAME_BYTES): "
                "send it smaller (a lower JPEG quality or resolution)"
            )
        if frame.data == self._last:
            return (
                f"frame {index} is a byte-for-byte duplicate of frame {index - 1}: it adds no view; send the next frame"
            )
        return None  # the intrinsics are checked against the frame's size with its features (session_features)

    async def _add(self, frame: Frame, index: int) -> FrameResult:
        engine = self.engine
        deadline = frame.received + engine.settings.request_timeout_s
        started = time.monotonic()
        try:
            crop, features, failure = await self._decode(frame, index, deadline)
        except ServiceError as error:
            if error.kind is ErrorKind.DEADLINE_EXCEEDED:
                raise
            return self._rejected(index, _frame_message(error.message, index), frame, time.monotonic() - started)
        preprocess_s = time.monotonic() - started  # in the frame's timing; the frame histogram has the whole
        if index == 0:
            self._first = crop
            update, failure = await self._add_to_session(features, failure)
            self._adan.append(None)
            self._answers.append(reference_poses())
            self._basis.append(np.eye(3))
            self._support.append(FrameSupport())
            timing = Timing(0.0, preprocess_s, 0.0, 0.0)
        else:
            assert self._first is not None
            pair = asyncio.ensure_future(engine.model_pair(self._first, crop, deadline))
            adding = asyncio.ensure_future(self._add_to_session(features, failure))
            try:
                answer, (update, failure) = await asyncio.gather(pair, adding)
            except BaseException:
                drop_jobs([pair, adding])
                raise
            self._adan.append(answer.images[1])
            timing = Timing(answer.timing.queue_s, preprocess_s, answer.timing.inference_s, 0.0)
        self._last = frame.data
        self._boxes.append(crop.box)
        recomputed = await self._update(index)
        return self._result(index, update, recomputed, frame, timing, failure)

    async def _add_to_session(self, features: Any, failure: str | None) -> tuple[FrameUpdate | None, str | None]:
        """The frame added to the session's matches (geometry on; in the pool), and what failed in its features
        (`failure`) or in the matching (add_or_skip)."""
        if self.session is None:
            return None, failure
        update, failed = await self.engine.in_pool(add_or_skip, self.session, features)
        return update, failure or failed

    async def _decode(self, frame: Frame, index: int, deadline: float) -> tuple[Any, Any, str | None]:
        """The frame's crop and (geometry on) its features, decoded side by side in the pool, and what failed in
        the features (None: nothing; the frame then has none)."""
        engine, settings = self.engine, self.engine.settings
        size, max_pixels = engine.info.image_size, settings.max_image_pixels
        jobs = [engine.in_pool(prepare_image, frame.data, frame.box, size, max_pixels, index, engine.finder)]
        if self.session is not None:
            jobs.append(engine.in_pool(features_or_none, frame.data, max_pixels, index, frame.intrinsics))
        try:
            # The crop first: a bad frame is reported by its crop, not again by its features.
            crop = await within(jobs[0], max(0.0, deadline - time.monotonic()))
            found = await within(jobs[1], max(0.0, deadline - time.monotonic())) if len(jobs) > 1 else (None, None)
        except asyncio.TimeoutError as error:
            drop_jobs(jobs)
            waited = time.monotonic() - frame.received
            raise ServiceError(
                ErrorKind.DEADLINE_EXCEEDED,
                f"frame {index} was not decoded within its deadline ({waited:.3f} s after arrival): the server is "
                "overloaded; retry the session later",
            ) from error
        except BaseException:
            drop_jobs(jobs)
            raise
        features, failure = found
        return crop, features, failure

    async def _update(self, index: int) -> list[int]:
        """Every answer whose inputs changed with frame `index`, computed again (in the pool); their indices."""
        if index == 0:
            return [0]
        if self.session is None:  # the model's answer for [frame 0, frame i]: nothing else changes
            adan = self._adan[index]
            assert adan is not None
            self._answers.append(first_k(adan, self.top_k))
            return [index]
        graph = self.session.graph
        self._basis.append(None)
        self._support.append(FrameSupport())
        self._answers.append(self._answers[0])  # a placeholder, computed below
        stale = [i for i in range(1, index + 1) if i == index or self._stale(i)]
        fresh = await self.engine.in_pool(self._answers_of, stale, graph.rotations.copy(), graph.reached.copy())
        for i, answer in zip(stale, fresh, strict=True):
            self._answers[i] = answer.poses
            self._basis[i] = graph.rotations[i].copy() if answer.reached else None
            self._support[i] = answer.support
        return stale

    def _stale(self, i: int) -> bool:
        """Whether frame i's answer no longer fits the session's solution."""
        graph, basis = self.session.graph, self._basis[i]  # type: ignore[union-attr]
        if bool(graph.reached[i]) != (basis is not None) or graph.support[i] != self._support[i]:
            return True
        return basis is not None and float(angle_deg(graph.rotations[i], basis)) > MOVED_DEG

    def _answers_of(self, frames: list[int], rotations: np.ndarray, reached: np.ndarray) -> list[FrameAnswer]:
        """frame_answer of each of `frames` (a decode-pool job: the modes over M + 1 hypotheses cost)."""
        supports = self.session.graph.support  # type: ignore[union-attr]
        out = []
        for i in frames:
            adan = self._adan[i]
            assert adan is not None
            out.append(frame_answer(adan, rotations[i] if reached[i] else None, supports[i], self.top_k))
        return out

    def _result(
        self,
        index: int,
        update: FrameUpdate | None,
        recomputed: list[int],
        frame: Frame,
        timing: Timing,
        failure: str | None = None,
    ) -> FrameResult:
        changed = [index]
        if self.session is not None:
            reached = [bool(r) for r in self.session.graph.reached]
            status = FrameStatus.ADDED if reached[index] else FrameStatus.NOT_REACHED
            changed = sorted({index, *(i for i in recomputed if self._moved(i))})
        else:
            reached, status = None, FrameStatus.ADDED
        timing.total_s = time.monotonic() - frame.received
        return FrameResult(
            index,
            status,
            self._message(index, status, update) if failure is None else _failure_message(index, failure),
            list(self._answers),
            reached,
            changed,
            recomputed,
            set_confidence([a.mass_within_15deg for a in self._answers]),
            timing,
            list(self._boxes),
        )

    def _moved(self, i: int) -> bool:
        """Whether frame i's top rotation is more than 1 degree from the one it was last reported with."""
        before = self._reported.get(i)
        now = self._answers[i].rotations[0].numpy()
        self._reported[i] = now.copy()
        return before is None or float(angle_deg(now, before)) > MOVED_DEG

    def _message(self, index: int, status: FrameStatus, update: FrameUpdate | None) -> str:
        if index == 0:
            return "frame 0 added: the reference frame, every pose is relative to it"
        if self.session is None:
            return f"frame {index} added: the model's answer for frames 0 and {index} (geometry off)"
        assert update is not None
        pairs = ", ".join(
            f"{j} ({inliers} inliers{'' if trusted else ', too few'})" for j, inliers, trusted in update.matched
        )
        if status is FrameStatus.ADDED:
            support = self.session.graph.support[index]
            return (
                f"frame {index} added: matched with frames {pairs}; its rotation is backed by {support.pairs} "
                f"pair(s), {support.inliers} inliers"
            )
        return (
            f"frame {index} added, but its matches do not connect it to frame 0 (matched with frames {pairs}; a pair "
            f"needs {MIN_INLIERS} inliers): its pose is the model's alone. Keep more overlap between consecutive "
            "frames (move less between them, avoid blur and blank views); a later frame may still connect it"
        )

    def _rejected(self, index: int, message: str, frame: Frame, preprocess_s: float) -> FrameResult:
        self.rejected += 1
        timing = Timing(0.0, preprocess_s, 0.0, time.monotonic() - frame.received)
        confidence = set_confidence([a.mass_within_15deg for a in self._answers])
        reached = [bool(r) for r in self.session.graph.reached] if self.session is not None else None
        return FrameResult(
            index,
            FrameStatus.REJECTED,
            message,
            list(self._answers),
            reached,
            [],
            [],
            confidence,
            timing,
            list(self._boxes),
        )


def _failure_message(index: int, failure: str) -> str:
    """The status message of a frame whose geometry failed (the server's fault, logged): added, the model's alone."""
    if index == 0:
        return (
            f"frame 0 added as the reference, but its geometry failed ({failure}): no later frame can be matched "
            "with it, so their poses are the model's alone; start a new session to use the matches"
        )
    return (
        f"frame {index} added, but its geometry failed ({failure}): its pose is the model's alone, and later frames "
        "are matched without it; the session goes on"
    )


def _frame_message(message: str, index: int) -> str:
    """A decoder's error about "image i" as the frame's: what was wrong, and that the session goes on."""
    return re.sub(rf"\bimage {index}\b", f"frame {index}", message, count=1) + " (not added; the session goes on)"

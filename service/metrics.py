"""Prometheus metrics of the service, in one registry per server (so tests can run several).

Latencies and sizes are histograms in base units (seconds, images), so replicas aggregate into
fleet percentiles. Every observation goes through `guarded`: a metrics bug never fails a request.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from typing import Any, TypeVar

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client.exposition import CONTENT_TYPE_LATEST, generate_latest

log = logging.getLogger("aden.metrics")

F = TypeVar("F", bound=Callable[..., Any])

# Seconds: from a sub-millisecond tiny model up to a slow CPU batch under load.
LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0)
FAMILIES = (
    "aden_requests_total",
    "aden_request_duration_seconds",
    "aden_queue_wait_seconds",
    "aden_preprocess_duration_seconds",
    "aden_geometry_duration_seconds",
    "aden_inference_duration_seconds",
    "aden_batch_images",
    "aden_batch_requests",
    "aden_queue_depth",
    "aden_images_total",
    "aden_rejected_total",
    "aden_stream_sessions_total",
    "aden_stream_sessions_active",
    "aden_stream_sessions_refused_total",
    "aden_stream_sessions_ended_total",
    "aden_stream_frames_total",
    "aden_stream_frame_duration_seconds",
    "aden_stream_session_frames",
    "aden_runtime_choice_ms",
)
# Frames a capture session held when it ended (the default limit is 200, service/settings.py).
SESSION_FRAME_BUCKETS = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000)
FRAME_STATUSES = ("added", "not_reached", "rejected")
# Why a capture session was refused before it started: every slot taken (ADEN_STREAM_MAX_SESSIONS), or the server
# warming up or draining.
SESSION_REFUSALS = ("no_slot", "unavailable")
# The gRPC status a started capture session ended with (service/grpc_service.py StreamPoses).
SESSION_END_CODES = (
    "OK",
    "CANCELLED",
    "INVALID_ARGUMENT",
    "DEADLINE_EXCEEDED",
    "RESOURCE_EXHAUSTED",
    "UNAVAILABLE",
    "INTERNAL",
)


def guarded(method: F) -> F:
    @functools.wraps(method)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return method(*args, **kwargs)
        except Exception:
            log.exception("metrics hook %s failed", method.__name__)
            return None

    return wrapper  # type: ignore[return-value]


class Metrics:
    def __init__(self, max_batch_images: int = 32) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.requests = Counter(
            "aden_requests", "Requests answered, by transport and status code", ["transport", "code"], registry=r
        )
        self.request_duration = Histogram(
            "aden_request_duration_seconds", "Arrival to answer", ["transport"], buckets=LATENCY_BUCKETS, registry=r
        )
        self.queue_wait = Histogram(
            "aden_queue_wait_seconds", "Waiting for a batch", buckets=LATENCY_BUCKETS, registry=r
        )
        self.preprocess = Histogram(
            "aden_preprocess_duration_seconds", "Decode, crop, resize of a request", buckets=LATENCY_BUCKETS, registry=r
        )
        self.geometry = Histogram(
            "aden_geometry_duration_seconds",
            "SIFT features and pair matching of a request with geometry on (from queueing to the last pair)",
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.inference = Histogram(
            "aden_inference_duration_seconds", "One model call (per batch)", buckets=LATENCY_BUCKETS, registry=r
        )
        size_buckets = sorted({1, 2, 4, 8, 10, 16, 20, 32, 48, 64, 96, 128, max_batch_images})
        self.batch_images = Histogram("aden_batch_images", "Images per model call", buckets=size_buckets, registry=r)
        self.batch_requests = Histogram(
            "aden_batch_requests", "Requests per model call", buckets=size_buckets, registry=r
        )
        self.queue_depth = Gauge("aden_queue_depth", "Requests waiting for a batch", registry=r)
        self.images = Counter("aden_images", "Images computed by the model", registry=r)
        self.rejected = Counter(
            "aden_rejected",
            "Requests refused before any route saw them (unauthenticated, body_too_large, upload_timeout)",
            ["transport", "reason"],
            registry=r,
        )

        # Capture sessions (gRPC StreamPoses, service/sessions.py).
        self.stream_sessions = Counter("aden_stream_sessions", "Capture sessions started", registry=r)
        self.stream_sessions_active = Gauge("aden_stream_sessions_active", "Capture sessions open now", registry=r)
        self.stream_sessions_refused = Counter(
            "aden_stream_sessions_refused",
            "Capture sessions refused before they started, by reason (no_slot: every slot taken; unavailable: "
            "warming up or draining)",
            ["reason"],
            registry=r,
        )
        self.stream_sessions_ended = Counter(
            "aden_stream_sessions_ended",
            "Capture sessions that started and ended, by the gRPC status they ended with",
            ["code"],
            registry=r,
        )
        for reason in SESSION_REFUSALS:  # at 0 from the start, as the frames' statuses
            self.stream_sessions_refused.labels(reason=reason)
        for code in SESSION_END_CODES:
            self.stream_sessions_ended.labels(code=code)
        self.stream_frames = Counter(
            "aden_stream_frames",
            "Frames of capture sessions answered, by status (added, not_reached, rejected)",
            ["status"],
            registry=r,
        )
        for status in FRAME_STATUSES:  # at 0 from the start, so a rate over each exists before its first frame
            self.stream_frames.labels(status=status)
        self.stream_frame_duration = Histogram(
            "aden_stream_frame_duration_seconds",
            "A capture session's frame: its arrival to its answer (decode, model, matching and averaging)",
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.stream_session_frames = Histogram(
            "aden_stream_session_frames",
            "Frames a capture session held when it ended",
            buckets=SESSION_FRAME_BUCKETS,
            registry=r,
        )
        # Set once at start: runtime auto's measured (or cached) candidates; no samples where the flags chose.
        self.runtime_choice = Gauge(
            "aden_runtime_choice_ms",
            "At start, each candidate runtime and precision's median forward of one set of `images` (runtime and "
            "precision auto: model/measured_choice.py); accurate: it passed the check against fp32; chosen: it serves",
            ["runtime", "precision", "images", "accurate", "chosen"],
            registry=r,
        )

    @guarded
    def observe_request(self, transport: str, code: str, seconds: float) -> None:
        self.requests.labels(transport=transport, code=code).inc()
        self.request_duration.labels(transport=transport).observe(seconds)

    @guarded
    def observe_preprocess(self, seconds: float) -> None:
        self.preprocess.observe(seconds)

    @guarded
    def observe_geometry(self, seconds: float) -> None:
        self.geometry.observe(seconds)

    @guarded
    def observe_queue_wait(self, seconds: float) -> None:
        self.queue_wait.observe(seconds)

    @guarded
    def observe_batch(self, requests: int, images: int, seconds: float) -> None:
        self.inference.observe(seconds)
        self.batch_images.observe(images)
        self.batch_requests.observe(requests)
        self.images.inc(images)

    @guarded
    def observe_rejected(self, transport: str, reason: str) -> None:
        self.rejected.labels(transport=transport, reason=reason).inc()

    @guarded
    def set_queue_depth(self, depth: int) -> None:
        self.queue_depth.set(depth)

    @guarded
    def session_started(self) -> None:
        self.stream_sessions.inc()
        self.stream_sessions_active.inc()

    @guarded
    def session_refused(self, reason: str) -> None:
        self.stream_sessions_refused.labels(reason=reason).inc()

    @guarded
    def session_released(self) -> None:
        """The session's slot was freed."""
        self.stream_sessions_active.dec()

    @guarded
    def session_ended(self, code: str, frames: int) -> None:
        """A started session ended with gRPC status `code`, holding `frames`."""
        self.stream_sessions_ended.labels(code=code).inc()
        self.stream_session_frames.observe(frames)

    @guarded
    def observe_frame(self, status: str, seconds: float) -> None:
        self.stream_frames.labels(status=status).inc()
        self.stream_frame_duration.observe(seconds)

    @guarded
    def set_runtime_choice(self, choice: dict[str, Any] | None) -> None:
        """`choice`: ModelInfo.runtime_choice (model/measured_choice.py Verdict.to_dict)."""
        for row in (choice or {}).get("measured", []):
            for images, ms in row["median_ms"].items():
                self.runtime_choice.labels(
                    runtime=row["runtime"],
                    precision=row["precision"],
                    images=images,
                    accurate=str(row["accurate"]).lower(),
                    chosen=str(row["chosen"]).lower(),
                ).set(ms)

    def exposition(self) -> tuple[bytes, str]:
        return generate_latest(self.registry), CONTENT_TYPE_LATEST

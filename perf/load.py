"""The load generator of `aden loadtest`: closed-loop concurrency and open-loop request rates, one level at a time.

Closed loop (perf_analyzer's --concurrency-range): C workers, each sending its next request as soon as
its last one is answered. Open loop (--request-rate-range): requests sent on a schedule (constant gaps or
Poisson arrivals) whatever the answers do; latency counts from the scheduled send time, so a stalled
server cannot hide its queue from the figures (no coordinated omission). Every level is bounded by a
request count and by seconds.
"""

from __future__ import annotations

import asyncio
import math
import random
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field

from perf.stats import PERCENTILES, percentile
from service.client.results import PoseEstimate, PoseServiceError

# Sends one request (a list of encoded photos) and returns the answer; raises PoseServiceError on failure.
Send = Callable[[Sequence[bytes]], Awaitable[PoseEstimate]]
OK = "ok"


@dataclass
class Sample:
    """One request of a level: when it was (meant to be) sent, how long it took, how it ended."""

    started: float  # time.monotonic()
    latency_s: float
    status: str  # "ok", an HTTP status ("429"), a gRPC status name ("RESOURCE_EXHAUSTED") or a client code
    images: int
    server: dict[str, float] = field(default_factory=dict)  # the answer's own timing (seconds)


def status_of(error: PoseServiceError) -> str:
    return str(error.status) if error.status is not None else error.code


async def _one(send: Send, images: Sequence[bytes], started: float) -> Sample:
    try:
        answer = await send(images)
    except PoseServiceError as error:
        return Sample(started, time.monotonic() - started, status_of(error), len(images))
    except Exception as error:  # the load test reports a failure of any kind instead of dying
        return Sample(started, time.monotonic() - started, type(error).__name__, len(images))
    t = answer.timing
    server = {"queue_s": t.queue_s, "preprocess_s": t.preprocess_s, "inference_s": t.inference_s, "total_s": t.total_s}
    return Sample(started, time.monotonic() - started, OK, len(images), server)


async def closed_loop(
    send: Send, payloads: Sequence[Sequence[bytes]], concurrency: int, max_requests: int, duration_s: float
) -> list[Sample]:
    """`concurrency` workers back to back until `max_requests` were sent or `duration_s` passed."""
    if concurrency < 1 or max_requests < 1:
        raise ValueError("concurrency and max_requests must be >= 1")
    samples: list[Sample] = []
    deadline = time.monotonic() + duration_s
    sent = 0

    async def worker() -> None:
        nonlocal sent
        while sent < max_requests and time.monotonic() < deadline:
            images = payloads[sent % len(payloads)]
            sent += 1
            samples.append(await _one(send, images, time.monotonic()))

    await asyncio.gather(*(worker() for _ in range(concurrency)))
    return samples


def arrival_times(rate: float, max_requests: int, duration_s: float, arrivals: str, seed: int = 0) -> list[float]:
    """Send offsets (seconds from the start) of an open-loop level: constant gaps of 1/rate, or Poisson arrivals
    (exponential gaps of mean 1/rate), at most `max_requests` of them, all before `duration_s`."""
    if rate <= 0:
        raise ValueError(f"rate must be > 0 requests/s, got {rate}")
    if arrivals not in ("constant", "poisson"):
        raise ValueError(f"arrivals must be constant or poisson, got {arrivals!r}")
    rng = random.Random(seed)
    times, t = [], 0.0
    while len(times) < max_requests and t < duration_s:
        times.append(t)
        t = t + rng.expovariate(rate) if arrivals == "poisson" else len(times) / rate  # no accumulated rounding
    return times


async def open_loop(
    send: Send,
    payloads: Sequence[Sequence[bytes]],
    rate: float,
    max_requests: int,
    duration_s: float,
    arrivals: str = "poisson",
    max_outstanding: int = 256,
    drain_s: float = 60.0,
    seed: int = 0,
) -> list[Sample]:
    """Requests sent at `rate` per second. Beyond `max_outstanding` unanswered ones, a send is counted as
    "client_overflow" rather than made (the generator's own bound); unanswered after `drain_s`: "client_timeout"."""
    offsets = arrival_times(rate, max_requests, duration_s, arrivals, seed)
    start = time.monotonic()
    tasks: list[asyncio.Task[Sample]] = []
    samples: list[Sample] = []
    for index, offset in enumerate(offsets):
        scheduled = start + offset
        delay = scheduled - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        images = payloads[index % len(payloads)]
        if sum(not t.done() for t in tasks) >= max_outstanding:
            samples.append(Sample(scheduled, 0.0, "client_overflow", len(images)))
            continue
        tasks.append(asyncio.create_task(_one(send, images, scheduled)))
    if tasks:
        done, pending = await asyncio.wait(tasks, timeout=drain_s)
        for task in pending:
            task.cancel()
        samples += [task.result() for task in done]
        samples += [Sample(start, drain_s, "client_timeout", 0) for _ in pending]
    return samples


def summarise(samples: Sequence[Sample], wall_s: float) -> dict:
    """One level's client-side figures: throughput of answered sets and images, latency percentiles of the
    answered requests, and every outcome counted by status."""
    ok = [s for s in samples if s.status == OK]
    latencies = [1000 * s.latency_s for s in ok]
    by_status: dict[str, int] = {}
    for s in samples:
        by_status[s.status] = by_status.get(s.status, 0) + 1
    row: dict = {
        "requests": len(samples),
        "ok": len(ok),
        "errors": {k: v for k, v in sorted(by_status.items()) if k != OK},
        "wall_s": wall_s,
        "sets_per_s": len(ok) / wall_s if wall_s > 0 else math.nan,
        "images_per_s": sum(s.images for s in ok) / wall_s if wall_s > 0 else math.nan,
        "latency_ms": {f"p{q}": percentile(latencies, q) for q in PERCENTILES},
    }
    row["latency_ms"]["mean"] = sum(latencies) / len(latencies) if latencies else math.nan
    row["latency_ms"]["max"] = max(latencies) if latencies else math.nan
    # The answers' own timing: what the server says it spent, and what is left for transport and the client.
    if ok:
        server_total = [1000 * s.server.get("total_s", math.nan) for s in ok]
        row["answer_timing_ms"] = {
            stage: percentile([1000 * s.server.get(f"{stage}_s", math.nan) for s in ok], 50)
            for stage in ("queue", "preprocess", "inference", "total")
        }
        row["answer_timing_ms"]["outside_server_p50"] = percentile(
            [lat - srv for lat, srv in zip(latencies, server_total, strict=True)], 50
        )
    return row

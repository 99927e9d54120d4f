"""perf/load.py against a fake service: closed-loop bounds and concurrency, open-loop schedules, outcomes by status."""

from __future__ import annotations

import asyncio

import pytest

from perf import load
from service.client.results import ModelRef, PoseEstimate, PoseServiceError, Timing

PAYLOADS = [[b"a", b"b"], [b"a", b"b", b"c"]]


def _answer() -> PoseEstimate:
    model = ModelRef("tiny", "v", "tiny")
    timing = Timing(0.001, 0.002, 0.003, 0.007)
    return PoseEstimate(
        request_id="r", images=[], model=model, camera_convention="opencv", timing=timing, transport="x"
    )


class FakeService:
    def __init__(self, fail_every: int = 0) -> None:
        self.in_flight = self.peak = self.calls = 0
        self.fail_every = fail_every

    async def send(self, images):
        self.calls += 1
        self.in_flight += 1
        self.peak = max(self.peak, self.in_flight)
        try:
            await asyncio.sleep(0.001)
            if self.fail_every and self.calls % self.fail_every == 0:
                raise PoseServiceError("overloaded", "busy", status=429)
            return _answer()
        finally:
            self.in_flight -= 1


def test_closed_loop_keeps_c_requests_in_flight_and_stops_at_the_bound():
    service = FakeService()
    samples = asyncio.run(load.closed_loop(service.send, PAYLOADS, concurrency=4, max_requests=20, duration_s=30))
    assert len(samples) == service.calls == 20
    assert service.peak == 4
    assert [s.images for s in samples].count(2) == 10  # payloads alternate
    row = load.summarise(samples, wall_s=1.0)
    assert row["ok"] == 20
    assert row["errors"] == {}
    assert row["sets_per_s"] == 20
    assert row["images_per_s"] == 50
    assert row["answer_timing_ms"]["total"] == pytest.approx(7.0)
    assert set(row["latency_ms"]) == {"p50", "p90", "p95", "p99", "mean", "max"}


def test_closed_loop_stops_at_its_time_bound():
    service = FakeService()
    samples = asyncio.run(load.closed_loop(service.send, PAYLOADS, concurrency=2, max_requests=10**6, duration_s=0.05))
    assert 0 < len(samples) < 10**6


def test_errors_are_counted_by_status():
    service = FakeService(fail_every=3)
    samples = asyncio.run(load.closed_loop(service.send, PAYLOADS, concurrency=1, max_requests=9, duration_s=30))
    row = load.summarise(samples, wall_s=1.0)
    assert row["ok"] == 6
    assert row["errors"] == {"429": 3}


def test_arrival_schedules():
    constant = load.arrival_times(10, max_requests=100, duration_s=1.0, arrivals="constant")
    assert len(constant) == 10
    assert constant[1] == pytest.approx(0.1)
    poisson = load.arrival_times(50, max_requests=10**6, duration_s=20.0, arrivals="poisson", seed=1)
    assert 900 < len(poisson) < 1100  # 1000 expected
    assert all(b > a for a, b in zip(poisson, poisson[1:], strict=False))
    assert len(load.arrival_times(1000, max_requests=7, duration_s=10, arrivals="poisson")) == 7
    with pytest.raises(ValueError, match="rate"):
        load.arrival_times(0, 10, 1.0, "constant")


def test_open_loop_sends_on_schedule_and_bounds_outstanding_requests():
    service = FakeService()
    samples = asyncio.run(
        load.open_loop(service.send, PAYLOADS, rate=200, max_requests=10, duration_s=5, arrivals="constant")
    )
    assert len(samples) == 10
    assert all(s.status == load.OK for s in samples)

    async def never(images):
        await asyncio.sleep(3600)

    samples = asyncio.run(
        load.open_loop(never, PAYLOADS, rate=1000, max_requests=6, duration_s=5, max_outstanding=2, drain_s=0.05)
    )
    statuses = sorted(s.status for s in samples)
    assert statuses == ["client_overflow"] * 4 + ["client_timeout"] * 2

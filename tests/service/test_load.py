"""Load and faults against `aden serve` processes of known capacity: overload, soak (slow), SIGTERM under load.

The model call of these servers sleeps 0.2 s more than the tiny model needs (tests/service/slow_serve.py)
and a batch holds 10 images, i.e. two requests of 5 photos: capacity is about 10 requests/s whatever
else the machine runs. The client is open-loop (requests leave on a schedule, not when answers come),
half REST, half gRPC; every request's status and latency is kept.
"""

from __future__ import annotations

import asyncio
import io
import json
import time
from dataclasses import dataclass

import grpc
import httpx
import numpy as np
import pytest
from PIL import Image

from service.grpc_stubs import pose_service_pb2_grpc as pb_grpc
from tests.service.conftest import grpc_request
from tests.service.process import ServedProcess

MODEL_DELAY_S = 0.2
IMAGES_PER_REQUEST = 5
QUEUE = 8  # max_queue_requests
MiB = 1024 * 1024
FLAGS = (
    "--max-batch-images", "10",
    "--max-queue-delay-ms", "5",
    "--max-queue-requests", str(QUEUE),
    "--retry-after-s", "1",
    "--grace-period-s", "10",
)  # fmt: skip


@dataclass
class Outcome:
    transport: str
    status: str  # "200", "429", "503", "OK", "RESOURCE_EXHAUSTED", ..., or "error:<kind>"
    latency_s: float
    sent_at: float


def photo_set(seed: int = 0) -> list[bytes]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(IMAGES_PER_REQUEST):
        buffer = io.BytesIO()
        Image.fromarray(rng.integers(0, 256, (96, 96, 3), dtype=np.uint8)).save(buffer, format="JPEG")
        out.append(buffer.getvalue())
    return out


class Load:
    """One asyncio client of both transports against a served process."""

    def __init__(self, served: ServedProcess) -> None:
        self.served = served
        self.images = photo_set()
        self.files = [("images", (f"{i}.jpg", d, "image/jpeg")) for i, d in enumerate(self.images)]
        self.request = grpc_request(self.images)

    async def __aenter__(self) -> Load:
        limits = httpx.Limits(max_connections=400, max_keepalive_connections=100)
        self.client = httpx.AsyncClient(base_url=self.served.url, timeout=60, limits=limits)
        self.channel = grpc.aio.insecure_channel(self.served.grpc_target)
        self.stub = pb_grpc.PoseServiceStub(self.channel)
        return self

    async def __aexit__(self, *exc) -> None:
        await self.client.aclose()
        await self.channel.close()

    async def one(self, transport: str) -> Outcome:
        sent = time.monotonic()
        if transport == "rest":
            try:
                response = await self.client.post("/v1/poses", files=self.files)
                status = str(response.status_code)
            except httpx.HTTPError as error:
                status = f"error:{type(error).__name__}"
        else:
            try:
                await self.stub.EstimatePoses(self.request, timeout=60)
                status = "OK"
            except grpc.aio.AioRpcError as error:
                status = error.code().name
        return Outcome(transport, status, time.monotonic() - sent, sent)

    async def open_loop(self, rate: float, seconds: float) -> list[Outcome]:
        """Requests leave every 1/rate s for `seconds`, alternating transports, whatever the answers."""
        start, tasks = time.monotonic(), []
        count = int(rate * seconds)
        for i in range(count):
            await asyncio.sleep(max(0.0, start + i / rate - time.monotonic()))
            tasks.append(asyncio.create_task(self.one("rest" if i % 2 else "grpc")))
        return list(await asyncio.gather(*tasks))

    async def closed_loop(self, workers: int, seconds: float, stop: asyncio.Event | None = None) -> list[Outcome]:
        """`workers` clients, each sending its next request when its last one is answered, for `seconds` or until
        `stop` is set."""
        end, results = time.monotonic() + seconds, []

        async def worker(index: int) -> None:
            while time.monotonic() < end and not (stop and stop.is_set()):
                outcome = await self.one("rest" if index % 2 else "grpc")
                results.append(outcome)
                if outcome.status not in ("200", "OK"):
                    await asyncio.sleep(0.02)  # a client's back-off, so a refusing server is not spun on

        await asyncio.gather(*(worker(i) for i in range(workers)))
        return results


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def server_side_seconds(served: ServedProcess, codes: set[str]) -> list[float]:
    """From the server's own log line per request: arrival to answer, without the client's overhead."""
    out = []
    for line in served.stderr().splitlines():
        if line.startswith("{") and '"aden.access"' in line:
            entry = json.loads(line)
            if entry.get("code") in codes:
                out.append(entry["total_s"])
    return out


def answered(served: ServedProcess) -> float:
    return sum(served.metrics().get("aden_requests", {}).values())


@pytest.fixture(scope="module")
def capacity_server(tiny_checkpoint):
    running = ServedProcess(tiny_checkpoint, *FLAGS, model_delay_s=MODEL_DELAY_S).start()
    yield running
    running.stop()


@pytest.fixture(scope="module")
def capacity(capacity_server) -> float:
    """Requests/s the server completes with the queue kept full (closed loop, QUEUE clients)."""

    async def measure():
        async with Load(capacity_server) as load:
            await load.closed_loop(QUEUE, 1.0)  # warm connections
            started = time.monotonic()
            results = await load.closed_loop(QUEUE, 4.0)
            return results, time.monotonic() - started

    results, elapsed = asyncio.run(measure())
    assert all(r.status in ("200", "OK") for r in results), {r.status for r in results}
    return len(results) / elapsed


# A load test: its bounds are latencies (the server sheds within 50 ms at p99), so it runs with `make reliability`
# (docs/reliability.md's figures) and `make test-slow`, not in the default suite, where a loaded machine decides
# them (p99 66 ms once with a training run beside it). The default suite's overload test holds the model with an
# event and checks the exact split and one answer each (test_overload_and_deadlines.py).
@pytest.mark.slow
def test_overload_sheds_fast_and_answers_every_request_once(capacity_server, capacity, figures):
    rate, seconds = 4 * capacity, 6.0
    before = answered(capacity_server)
    logged_before = len(server_side_seconds(capacity_server, {"429", "RESOURCE_EXHAUSTED"}))

    async def run():
        async with Load(capacity_server) as load:
            return await load.open_loop(rate, seconds)

    results = asyncio.run(run())
    accepted = [r.latency_s for r in results if r.status in ("200", "OK")]
    shed = [r.latency_s for r in results if r.status in ("429", "RESOURCE_EXHAUSTED")]
    others = [r for r in results if r.status not in ("200", "OK", "429", "RESOURCE_EXHAUSTED")]
    assert not others, {r.status for r in others}
    assert len(accepted) + len(shed) == len(results) == int(rate * seconds)
    # Exactly one answer each, as the server counted them (both transports).
    assert answered(capacity_server) - before == len(results)
    # About 3/4 of the offered load is excess: shed, quickly.
    assert 0.5 < len(shed) / len(results) < 0.9
    # Bound of an accepted request: QUEUE requests ahead, served 2 per model call, plus its own call.
    # A model call costs at least MODEL_DELAY_S + 0.05 s, and what the capacity measured on this machine just
    # before says (2 requests a call): a machine busy with other work makes every call slower, not the bound wrong.
    call_s = max(MODEL_DELAY_S + 0.05, 2 / capacity)
    accepted_bound_s = (QUEUE / 2 + 1) * call_s * 2  # x2: slack for a busy 2-core machine
    shed_server = server_side_seconds(capacity_server, {"429", "RESOURCE_EXHAUSTED"})[logged_before:]
    figures.record(
        "overload",
        capacity_rps=round(capacity, 2),
        offered_rps=round(rate, 2),
        seconds=seconds,
        requests=len(results),
        accepted=len(accepted),
        shed=len(shed),
        shed_p50_ms=round(1000 * percentile(shed, 50), 1),
        shed_p99_ms=round(1000 * percentile(shed, 99), 1),
        shed_max_ms=round(1000 * max(shed), 1),
        shed_p99_ms_rest=round(1000 * percentile([r.latency_s for r in results if r.status == "429"], 99), 1),
        shed_p99_ms_grpc=round(
            1000 * percentile([r.latency_s for r in results if r.status == "RESOURCE_EXHAUSTED"], 99), 1
        ),
        shed_server_side_p50_ms=round(1000 * percentile(shed_server, 50), 2),
        shed_server_side_p99_ms=round(1000 * percentile(shed_server, 99), 2),
        accepted_p50_ms=round(1000 * percentile(accepted, 50), 1),
        accepted_p99_ms=round(1000 * percentile(accepted, 99), 1),
        accepted_bound_ms=round(1000 * accepted_bound_s),
        goodput_rps=round(len(accepted) / seconds, 2),
        model_delay_s=MODEL_DELAY_S,
        max_queue_requests=QUEUE,
    )
    assert len(shed_server) == len(shed)
    assert percentile(shed_server, 99) < 0.05, "the server is slow to shed"
    assert percentile(shed, 99) < 0.5, "shedding is not fast, as the client sees it"
    assert percentile(accepted, 99) < accepted_bound_s


@pytest.mark.slow
def test_soak_at_80_percent_of_capacity(capacity_server, capacity, figures):
    """Three minutes at 80 % of capacity: no errors, RSS flat, latency stable."""
    rate, seconds, window = 0.8 * capacity, 180.0, 30.0
    samples: list[tuple[float, int]] = []

    async def sample_rss(stop: asyncio.Event) -> None:
        while not stop.is_set():
            samples.append((time.monotonic(), capacity_server.rss_bytes()))
            await asyncio.sleep(5)

    async def run():
        stop = asyncio.Event()
        async with Load(capacity_server) as load:
            sampler = asyncio.create_task(sample_rss(stop))
            results = await load.open_loop(rate, seconds)
            stop.set()
            await sampler
            return results

    fds_before, threads_before = capacity_server.open_fds(), capacity_server.threads()
    results = asyncio.run(run())
    start = min(r.sent_at for r in results)
    errors = [r for r in results if r.status not in ("200", "OK")]
    windows = []
    for w in range(int(seconds // window)):
        in_window = [r.latency_s for r in results if w * window <= r.sent_at - start < (w + 1) * window]
        windows.append(
            {"from_s": w * window, "p50_ms": round(1000 * percentile(in_window, 50), 1),
             "p99_ms": round(1000 * percentile(in_window, 99), 1), "requests": len(in_window)}
        )  # fmt: skip
    first_minute = [rss for t, rss in samples if t - samples[0][0] < 60]
    last_minute = [rss for t, rss in samples if samples[-1][0] - t < 60]
    growth = (np.mean(last_minute) - np.mean(first_minute)) / MiB
    figures.record(
        "soak",
        seconds=seconds,
        offered_rps=round(rate, 2),
        capacity_rps=round(capacity, 2),
        requests=len(results),
        errors=len(errors),
        rss_first_minute_mib=round(np.mean(first_minute) / MiB, 1),
        rss_last_minute_mib=round(np.mean(last_minute) / MiB, 1),
        rss_growth_mib=round(growth, 1),
        rss_max_mib=round(max(rss for _, rss in samples) / MiB, 1),
        windows=windows,
        open_fds=[fds_before, capacity_server.open_fds()],
        threads=[threads_before, capacity_server.threads()],
    )
    assert not errors, {r.status for r in errors}
    assert growth < 20, f"RSS grew {growth:.1f} MiB"
    p99s = [w["p99_ms"] for w in windows]
    assert max(p99s) < 3 * min(p99s) + 200, p99s
    assert capacity_server.open_fds() <= fds_before + 10


def drain_log(log: str) -> tuple[int, list[str], bool]:
    """From the server's log: requests in flight when it began draining, the codes it answered after that line
    (in order), and whether its grace period ran out."""
    in_flight, codes, over = None, [], False
    for line in log.splitlines():
        if not line.startswith("{"):
            continue
        entry = json.loads(line)
        if entry.get("message") == "draining":
            in_flight = entry["in_flight"]
        elif entry.get("message") == "grace period over":
            over = True
        elif in_flight is not None and entry.get("logger") == "aden.access":
            codes.append(entry["code"])
    assert in_flight is not None, "the server never logged that it was draining"
    return in_flight, codes, over


def test_sigterm_under_load_answers_in_flight_refuses_new_and_exits_within_grace(tiny_checkpoint, figures):
    """Which requests the server held when the signal came is read from its own log, not guessed from the
    client's clock: each one must be answered, whatever a busy machine does to the order of sends and signal."""
    served = ServedProcess(tiny_checkpoint, *FLAGS, "--shutdown-delay-s", "0.5", model_delay_s=MODEL_DELAY_S).start()
    grace_s = 10.0
    try:

        async def run():
            async with Load(served) as load:
                stop = asyncio.Event()  # the load goes on until the server has exited, however late the signal
                load_task = asyncio.create_task(load.closed_loop(QUEUE - 2, 120.0, stop))  # never over the limit
                await asyncio.sleep(2.0)
                signalled = time.monotonic()
                served.terminate()
                while served.process.poll() is None and time.monotonic() < signalled + grace_s + 5:
                    await asyncio.sleep(0.02)
                exited = time.monotonic()
                stop.set()
                results = await load_task
                return results, signalled, exited

        results, signalled, exited = asyncio.run(run())
        exit_code = served.wait(timeout=5)
        log = served.stderr()
    finally:
        served.kill()
        served.stop()
    before = [r for r in results if r.sent_at + r.latency_s < signalled]  # answered before the signal
    after = [r for r in results if r.sent_at > signalled]
    # After the signal: 503 while not ready, then no listener; a request written onto a keep-alive connection
    # just as the server closes it gets no answer (ReadError), and the server never admitted it; a gRPC call
    # that reaches the closing server's transport is ended CANCELLED by it (seen once on a loaded machine).
    refused = {"503", "UNAVAILABLE", "CANCELLED", "error:ConnectError", "error:ReadError", "error:RemoteProtocolError"}
    assert before, "no load before SIGTERM"
    assert all(r.status in ("200", "OK") for r in before), {r.status for r in before}
    assert after, "no request after SIGTERM"
    assert all(r.status in refused | {"200", "OK"} for r in after), {r.status for r in after}
    assert any(r.status in refused for r in after)
    # The requests in flight when the server began draining were all answered: after that line it answered only
    # 200 / OK (at least one per request it held) and refusals, and its grace period did not run out.
    held, codes_after, grace_over = drain_log(log)
    assert held >= 1, "no request was in flight when the server began draining"
    assert set(codes_after) <= {"200", "OK", "503", "UNAVAILABLE"}, codes_after
    assert sum(code in ("200", "OK") for code in codes_after) >= held, (held, codes_after)
    assert not grace_over
    in_flight_at_signal = [r for r in results if r.sent_at < signalled < r.sent_at + r.latency_s]
    assert exit_code == 0
    assert '"message": "stopped"' in log
    drain_s = exited - signalled
    figures.record(
        "sigterm_under_load",
        requests=len(results),
        in_flight_at_signal=len(in_flight_at_signal),
        in_flight_at_drain=held,
        answered_ok_before_signal=sum(r.status in ("200", "OK") for r in before),
        after_signal={s: sum(r.status == s for r in after) for s in sorted({r.status for r in after})},
        exit_code=exit_code,
        drain_s=round(drain_s, 2),
        grace_s=grace_s,
        shutdown_delay_s=0.5,
    )
    assert drain_s < grace_s

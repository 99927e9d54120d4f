"""gRPC bounds on real servers: a slowly sent request message, connections, calls per connection."""

from __future__ import annotations

import socket
import threading
import time

import grpc
import httpx
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from service import grpc_limits
from tests.service.conftest import ServerThread, grpc_request, grpc_stub, settings_for, wait_for
from tests.service.h2_client import SlowGrpcClient

CLOCK_S = 1.0
ESTIMATE = "/pose.v1.PoseService/EstimatePoses"
SETTINGS_MAX_CONCURRENT_STREAMS = 0x3


@pytest.fixture(scope="module")
def clocked(tiny_checkpoint):
    """A 1 s clock on request messages and one call in flight per connection."""
    running = ServerThread(
        settings_for(tiny_checkpoint, upload_timeout_s=CLOCK_S, grpc_max_streams_per_connection=1)
    ).start()
    yield running
    running.stop()


def check(target: str, timeout: float = 10) -> int:
    """A health Check on a channel (and so a connection) of its own."""
    options = [("grpc.use_local_subchannel_pool", 1)]  # no subchannel shared with the test's other channels
    with grpc.insecure_channel(target, options=options) as channel:
        return health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=timeout).status


def test_a_slowly_sent_message_is_cut_off_by_the_clock(clocked, photos, figures):
    """The client declares a 1 MB message and sends it 200 bytes every 0.1 s (1 MB would take 8 minutes)."""
    client = SlowGrpcClient("127.0.0.1", clocked.server.grpc_port)
    try:
        started = time.monotonic()  # before the call starts, so the server's clock cannot have started earlier
        stream = client.start_call(ESTIMATE)
        sent = client.trickle(stream, client.message_prefix(1_000_000) + b"\x0a", b"\0" * 200, 0.1, give_up_s=15)
        answered_after = time.monotonic() - started
        status = client.headers[stream]
    finally:
        client.close()
    assert status.get("grpc-status") == str(grpc.StatusCode.DEADLINE_EXCEEDED.value[0]), status
    assert "did not arrive within 1 s" in status.get("grpc-message", "")
    assert CLOCK_S * 0.9 < answered_after < CLOCK_S + 3
    assert wait_for(
        lambda: clocked.sample("aden_rejected", "aden_rejected_total", transport="grpc", reason="upload_timeout") >= 1
    )
    # A message sent whole is not touched by the clock.
    channel, stub = grpc_stub(clocked.grpc_target)
    with channel:
        answer = stub.EstimatePoses(grpc_request([photos["chelsea.jpg"], photos["coffee.jpg"]]), timeout=30)
    assert len(answer.images) == 2
    figures.record(
        "grpc_message_clock",
        upload_timeout_s=CLOCK_S,
        answered_after_s=round(answered_after, 2),
        bytes_sent=sent,
        bytes_declared=1_000_000,
        bytes_per_s=2000,
        status="DEADLINE_EXCEEDED",
    )


def test_a_message_that_never_comes_is_cut_off_too(clocked):
    """grpcio's own client, its request held back: the call ends at the clock, not at the client's 20 s."""
    release = threading.Event()

    def held_back():
        release.wait(20)
        yield grpc_request([b"\xff\xd8\xff"] * 2)

    with grpc.insecure_channel(clocked.grpc_target) as channel:
        call = channel.stream_unary(ESTIMATE)
        started = time.monotonic()
        with pytest.raises(grpc.RpcError) as raised:
            call(held_back(), timeout=20)
        release.set()
    assert raised.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    assert "did not arrive within 1 s" in raised.value.details()
    assert time.monotonic() - started < CLOCK_S + 3


class ServerReads:
    """The server's reads of unary calls' request messages, in order: when each began and ended (its clock's wait).

    `held_clock_s`: the clock of the next read to begin, in place of CLOCK_S (one stall the test ends itself).
    """

    def __init__(self, monkeypatch) -> None:
        self.reads: list[dict[str, float | None]] = []
        self.held_clock_s: float | None = None
        real = grpc_limits._read_request

        async def observed(context, timeout_s, on_timeout):
            read = {"began": time.monotonic(), "ended": None}
            self.reads.append(read)
            clock, self.held_clock_s = self.held_clock_s or timeout_s, None
            try:
                return await real(context, clock, on_timeout)
            finally:
                read["ended"] = time.monotonic()

        monkeypatch.setattr(grpc_limits, "_read_request", observed)


def test_calls_beyond_the_stream_cap_wait_for_their_connection(clocked, figures, monkeypatch):
    """One call in flight per connection: a Check behind a stalled call waits for it; on its own connection not.

    The order comes from the server's side (ServerReads), not from sleeps: the Check is sent once the server is
    reading the stalled call, and must reach the server only after the clock cut that call off.
    """
    client = SlowGrpcClient("127.0.0.1", clocked.server.grpc_port)
    assert client.server_settings[SETTINGS_MAX_CONCURRENT_STREAMS] == 1
    client.close()
    server = ServerReads(monkeypatch)

    def held_back(release: threading.Event):
        release.wait(60)
        yield health_pb2.HealthCheckRequest()

    def stalled_check(channel: grpc.Channel, release: threading.Event) -> grpc.Future:
        call = channel.stream_unary(
            "/grpc.health.v1.Health/Check",
            request_serializer=health_pb2.HealthCheckRequest.SerializeToString,
            response_deserializer=health_pb2.HealthCheckResponse.FromString,
        )
        return call.future(held_back(release), timeout=60)

    release = threading.Event()
    with grpc.insecure_channel(clocked.grpc_target) as channel:
        stalled = stalled_check(channel, release)
        assert wait_for(lambda: len(server.reads) == 1, interval=0.01)  # the stalled call holds the one stream
        started = time.monotonic()
        queued = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=60)
        queued_s = time.monotonic() - started
        release.set()
        assert stalled.exception(timeout=30) is not None
        assert stalled.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    assert queued.status == health_pb2.HealthCheckResponse.SERVING
    assert len(server.reads) == 2
    stalled_read, queued_read = server.reads
    assert queued_read["began"] >= stalled_read["ended"], "the queued Check reached the server beside the stalled call"
    # On a connection of its own, a Check is answered while a stalled call holds the other connection's stream
    # (that stall on a long clock, ended by the test once the Check is answered).
    release = threading.Event()
    server.held_clock_s = 60.0
    with grpc.insecure_channel(clocked.grpc_target) as channel:
        stalled = stalled_check(channel, release)
        try:
            assert wait_for(lambda: len(server.reads) == 3, interval=0.01)
            started = time.monotonic()
            assert check(clocked.grpc_target, timeout=30) == health_pb2.HealthCheckResponse.SERVING
            alone_s = time.monotonic() - started
            assert not stalled.done(), "the stalled call ended before the Check on its own connection was answered"
        finally:
            release.set()
        assert stalled.result(timeout=30).status == health_pb2.HealthCheckResponse.SERVING
    figures.record(
        "grpc_stream_cap",
        streams_per_connection=1,
        advertised=1,
        queued_behind_stalled_s=round(queued_s, 2),
        own_connection_s=round(alone_s, 3),
    )


def test_connections_beyond_the_cap_are_refused_and_a_freed_slot_is_reused(tiny_checkpoint, figures):
    cap = 3
    running = ServerThread(settings_for(tiny_checkpoint, grpc_max_connections=cap)).start()
    options = [("grpc.use_local_subchannel_pool", 1)]
    channels = []
    try:
        for _ in range(cap):
            channel = grpc.insecure_channel(running.grpc_target, options=options)
            channels.append(channel)
            health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=10)
        started = time.monotonic()
        with pytest.raises(grpc.RpcError) as raised:
            check(running.grpc_target)
        refused_ms = (time.monotonic() - started) * 1000
        assert raised.value.code() == grpc.StatusCode.UNAVAILABLE
        # Below gRPC: a socket past the cap is accepted and closed at once.
        with socket.create_connection(("127.0.0.1", running.server.grpc_port), timeout=5) as raw:
            assert raw.recv(1024) == b""
        assert httpx.get(running.url + "/readyz", timeout=10).status_code == 200  # REST is not capped by it
        channels.pop().close()
        started = time.monotonic()
        assert wait_for(lambda: _serves(running.grpc_target))
        reused_ms = (time.monotonic() - started) * 1000
    finally:
        for channel in channels:
            channel.close()
        running.stop()
    figures.record(
        "grpc_connection_cap",
        cap=cap,
        accepted=cap,
        refused_code="UNAVAILABLE",
        refused_after_ms=round(refused_ms, 1),
        slot_reused_after_ms=round(reused_ms, 1),
    )


def _serves(target: str) -> bool:
    try:
        return check(target, timeout=2) == health_pb2.HealthCheckResponse.SERVING
    except grpc.RpcError:
        return False

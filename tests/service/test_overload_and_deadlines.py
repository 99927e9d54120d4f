"""Backpressure, deadlines, cancellation and model errors, against a server with a long batching window."""

from __future__ import annotations

import asyncio
import contextlib
import socket

import grpc
import httpx
import pytest

from service.grpc_stubs import pose_service_pb2_grpc as pb_grpc
from tests.service.conftest import ServerThread, grpc_request, post_poses, settings_for, wait_for

WINDOW_MS = 300


@pytest.fixture(scope="module")
def slow(tiny_checkpoint):
    """A fixed 300 ms batching window (every request waits in the queue) and room for only 3 in progress."""
    running = ServerThread(
        settings_for(
            tiny_checkpoint, max_queue_delay_ms=WINDOW_MS, batch_window="fixed", max_queue_requests=3, retry_after_s=2
        )
    ).start()
    yield running
    running.stop()


def pair(photos):
    return [("a.jpg", photos["chelsea.jpg"]), ("b.jpg", photos["coffee.jpg"])]


async def _flood(server, photos, count: int):
    async with (
        httpx.AsyncClient(base_url=server.url, timeout=60) as client,
        grpc.aio.insecure_channel(server.grpc_target) as channel,
    ):
        stub = pb_grpc.PoseServiceStub(channel)

        async def rest():
            response = await client.post("/v1/poses", files=[("images", (n, d)) for n, d in pair(photos)])
            return "rest", response.status_code, response.headers.get("retry-after")

        async def over_grpc():
            try:
                await stub.EstimatePoses(grpc_request([d for _, d in pair(photos)]), timeout=60)
            except grpc.aio.AioRpcError as error:
                return "grpc", error.code().name, error.details()
            return "grpc", "OK", None

        return await asyncio.gather(*(rest() if i % 2 else over_grpc() for i in range(count)))


def test_overload_answers_429_and_resource_exhausted_and_every_request_once(slow, photos):
    before = slow.metrics().get("aden_requests", {})
    results = asyncio.run(_flood(slow, photos, 12))
    assert len(results) == 12
    rest = [r for r in results if r[0] == "rest"]
    over_grpc = [r for r in results if r[0] == "grpc"]
    statuses = {code for _, code, _ in results}
    assert statuses <= {200, 429, "OK", "RESOURCE_EXHAUSTED"}, results
    assert any(code == 429 for _, code, _ in rest) or any(code == "RESOURCE_EXHAUSTED" for _, code, _ in over_grpc)
    assert any(code in (200, "OK") for _, code, _ in results)
    assert all(retry == "2" for _, code, retry in rest if code == 429)
    assert all("retry after 2 s" in details for _, code, details in over_grpc if code == "RESOURCE_EXHAUSTED")
    # Exactly one answer each: the server counted 12 more requests, over both transports.
    after = slow.metrics()["aden_requests"]
    counted = sum(after.values()) - sum(before.values())
    assert counted == 12


def test_expired_deadline_is_answered_and_never_computed(slow, photos):
    images_before = slow.sample("aden_images", "aden_images_total")
    # Already expired on arrival.
    response = post_poses(slow.url, pair(photos), headers={"X-Request-Timeout-Ms": "0"})
    assert response.status_code == 504
    assert response.json()["error"]["code"] == "deadline_exceeded"
    assert "not computed" in response.json()["error"]["message"]
    # Expires in the queue, before the 300 ms batching window closes.
    response = post_poses(slow.url, pair(photos), headers={"X-Request-Timeout-Ms": "60"})
    assert response.status_code == 504
    assert "waited for a batch" in response.json()["error"]["message"]
    with grpc.insecure_channel(slow.grpc_target) as channel, pytest.raises(grpc.RpcError) as raised:
        pb_grpc.PoseServiceStub(channel).EstimatePoses(grpc_request([d for _, d in pair(photos)]), timeout=0.06)
    assert raised.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    # The server counts it DEADLINE_EXCEEDED when it sees the deadline pass in its queue, or CANCELLED when a
    # loaded machine lets the client's 60 ms run out first; either way it must never reach the model (below).
    assert wait_for(
        lambda: (
            sum(
                slow.sample("aden_requests", "aden_requests_total", transport="grpc", code=code)
                for code in ("DEADLINE_EXCEEDED", "CANCELLED")
            )
            >= 1
        )
    )
    assert wait_for(lambda: slow.engine.batcher.depth == 0 and not slow.engine.batcher.busy)
    assert slow.sample("aden_images", "aden_images_total") == images_before, "the model ran an expired request"
    # And the server computes the next request.
    assert post_poses(slow.url, pair(photos)).status_code == 200


@contextlib.contextmanager
def rest_request_sent(url: str, images: list[tuple[str, bytes]]):
    """A raw connection that has sent a complete POST /v1/poses; leaving the block closes it unanswered."""
    files = [("images", (name, data, "application/octet-stream")) for name, data in images]
    request = httpx.Request("POST", url + "/v1/poses", files=files)
    body = request.read()
    address = httpx.URL(url)
    head = (
        f"POST /v1/poses HTTP/1.1\r\nHost: {address.host}\r\nContent-Type: {request.headers['content-type']}\r\n"
        f"Content-Length: {len(body)}\r\n\r\n"
    )
    with socket.create_connection((address.host, address.port)) as connection:
        connection.sendall(head.encode() + body)
        yield connection


def test_client_that_disconnects_has_its_work_dropped(slow, photos):
    images_before = slow.sample("aden_images", "aden_images_total")
    # The REST client sends its whole request, waits until the server holds it, then hangs up (before the
    # batching window closes). A client-side timeout instead may fire before a loaded server has read it.
    with rest_request_sent(slow.url, pair(photos)):
        assert wait_for(lambda: slow.engine.in_flight >= 1, timeout=5, interval=0.01)
    assert wait_for(lambda: slow.engine.in_flight == 0, timeout=5, interval=0.01)
    with grpc.insecure_channel(slow.grpc_target) as channel:
        future = pb_grpc.PoseServiceStub(channel).EstimatePoses.future(grpc_request([d for _, d in pair(photos)]))
        assert wait_for(lambda: slow.engine.in_flight >= 1, timeout=5, interval=0.01)
        future.cancel()
    assert wait_for(
        lambda: (
            slow.sample("aden_requests", "aden_requests_total", transport="rest", code="499") >= 1
            and slow.sample("aden_requests", "aden_requests_total", transport="grpc", code="CANCELLED") >= 1
        )
    ), slow.metrics()["aden_requests"]
    assert wait_for(lambda: slow.engine.in_flight == 0 and not slow.engine.batcher.busy)
    assert slow.sample("aden_images", "aden_images_total") == images_before, "the model ran a cancelled request"


def test_a_model_error_fails_only_its_batch(slow, photos):
    """Two requests (one per transport) share the failing batch: both get 500 / INTERNAL; the next batch succeeds."""
    predictor = slow.engine.predictor
    real = predictor.predict_prepared
    calls = []

    def fail_once(sets, top_k=5, geometry=None):
        calls.append(len(sets))
        if len(calls) == 1:
            raise RuntimeError("simulated CUDA out of memory")
        return real(sets, top_k, geometry)

    async def together():
        async with (
            httpx.AsyncClient(base_url=slow.url, timeout=60) as client,
            grpc.aio.insecure_channel(slow.grpc_target) as channel,
        ):
            stub = pb_grpc.PoseServiceStub(channel)

            async def over_grpc():
                try:
                    await stub.EstimatePoses(grpc_request([d for _, d in pair(photos)]), timeout=60)
                except grpc.aio.AioRpcError as error:
                    return error.code(), error.details()
                return grpc.StatusCode.OK, ""

            rest = client.post("/v1/poses", files=[("images", (n, d)) for n, d in pair(photos)])
            return await asyncio.gather(rest, over_grpc())

    predictor.predict_prepared = fail_once
    try:
        failed_rest, (grpc_code, grpc_details) = asyncio.run(together())
        assert calls[0] == 2, "the two requests were not one batch"
        assert failed_rest.status_code == 500
        assert failed_rest.json()["error"]["code"] == "internal"
        assert "simulated CUDA out of memory" in failed_rest.json()["error"]["message"]
        assert grpc_code == grpc.StatusCode.INTERNAL
        assert "simulated CUDA out of memory" in grpc_details
        assert post_poses(slow.url, pair(photos)).status_code == 200
        with grpc.insecure_channel(slow.grpc_target) as channel:
            answer = pb_grpc.PoseServiceStub(channel).EstimatePoses(grpc_request([d for _, d in pair(photos)]))
        assert len(answer.images) == 2
    finally:
        predictor.predict_prepared = real
    assert httpx.get(slow.url + "/readyz").status_code == 200


def test_many_disconnects_and_cancellations_leak_nothing(slow, photos):
    """18 REST clients that give up and 18 cancelled gRPC calls: no work computed, no task, thread or socket left."""
    # (The test process hosts the server: its threads and sockets are the server's plus this client's.)

    def loop_tasks() -> int:
        async def count() -> int:
            return len(asyncio.all_tasks())

        return asyncio.run_coroutine_threadsafe(count(), slow.server_loop).result(timeout=10)

    import psutil

    process = psutil.Process()
    wait_for(lambda: slow.engine.in_flight == 0 and not slow.engine.batcher.busy)
    tasks_before, threads_before, fds_before = loop_tasks(), process.num_threads(), process.num_fds()
    images_before = slow.sample("aden_images", "aden_images_total")

    async def abandon_rest():  # 3 at a time: the server admits 3 (the rest would be shed with 429)
        async with httpx.AsyncClient(base_url=slow.url, timeout=0.1) as client:
            files = [("images", (n, d)) for n, d in pair(photos)]
            return await asyncio.gather(
                *(client.post("/v1/poses", files=files) for _ in range(3)), return_exceptions=True
            )

    async def abandon_grpc():
        async with grpc.aio.insecure_channel(slow.grpc_target) as channel:
            stub = pb_grpc.PoseServiceStub(channel)
            calls = [stub.EstimatePoses(grpc_request([d for _, d in pair(photos)])) for _ in range(3)]
            await asyncio.sleep(0.1)
            for call in calls:
                call.cancel()

    outcomes = []
    for _ in range(6):
        outcomes += asyncio.run(abandon_rest())
        assert wait_for(lambda: slow.engine.in_flight == 0, timeout=5, interval=0.01)
        asyncio.run(abandon_grpc())
        assert wait_for(lambda: slow.engine.in_flight == 0, timeout=5, interval=0.01)
    assert all(isinstance(o, httpx.TimeoutException) for o in outcomes), outcomes
    assert wait_for(lambda: slow.engine.in_flight == 0 and slow.engine.batcher.depth == 0, timeout=10)
    assert wait_for(lambda: loop_tasks() <= tasks_before, timeout=10), (loop_tasks(), tasks_before)
    assert slow.sample("aden_images", "aden_images_total") == images_before, "the model ran abandoned requests"
    assert wait_for(lambda: process.num_fds() <= fds_before + 2, timeout=10), (process.num_fds(), fds_before)
    assert process.num_threads() <= threads_before + 2
    assert post_poses(slow.url, pair(photos)).status_code == 200


def test_not_ready_answers_503_and_unavailable(slow, photos):
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    from service.engine import State

    slow.engine.state = State.STARTING  # as during warm-up
    try:
        assert httpx.get(slow.url + "/readyz").status_code == 503
        assert httpx.get(slow.url + "/healthz").status_code == 200
        response = post_poses(slow.url, pair(photos))
        assert response.status_code == 503
        assert "warming up" in response.json()["error"]["message"]
        with grpc.insecure_channel(slow.grpc_target) as channel, pytest.raises(grpc.RpcError) as raised:
            pb_grpc.PoseServiceStub(channel).EstimatePoses(grpc_request([d for _, d in pair(photos)]), timeout=10)
        assert raised.value.code() == grpc.StatusCode.UNAVAILABLE
    finally:
        slow.engine.state = State.READY
    with grpc.insecure_channel(slow.grpc_target) as channel:
        status = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=10).status
    assert status == health_pb2.HealthCheckResponse.SERVING
    assert post_poses(slow.url, pair(photos)).status_code == 200

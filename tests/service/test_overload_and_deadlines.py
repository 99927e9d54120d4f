"""Backpressure, deadlines, cancellation and model errors, against a server with a long batching window."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import socket

import grpc
import httpx
import pytest

from service.engine import PoseQuery
from service.grpc_stubs import pose_service_pb2_grpc as pb_grpc
from tests.service.conftest import (
    ServerThread,
    batches_held,
    grpc_request,
    post_poses,
    settings_for,
    until,
    wait_for,
)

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


async def _flood(server, photos, count: int, hold):
    """`count` requests at once, alternating transports. The batching window is held, so the requests the
    server admits wait in its queue until every other one was answered; then they are let go."""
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

        calls = [asyncio.ensure_future(rest() if i % 2 else over_grpc()) for i in range(count)]
        admitted = server.settings.max_queue_requests
        try:
            shed = await until(lambda: sum(c.done() for c in calls) == count - admitted, timeout=60)
            assert shed, [c.done() for c in calls]
            assert server.engine.in_flight == admitted
        finally:
            hold.release()
        return await asyncio.gather(*calls)


def test_overload_answers_429_and_resource_exhausted_and_every_request_once(slow, photos):
    """12 requests at once against room for 3: the 3 admitted are held in the queue until the 9 others were shed,
    so the split is exact however the machine schedules the clients."""
    before = slow.metrics().get("aden_requests", {})
    with batches_held(slow) as hold:
        results = asyncio.run(_flood(slow, photos, 12, hold))
    assert len(results) == 12
    rest = [r for r in results if r[0] == "rest"]
    over_grpc = [r for r in results if r[0] == "grpc"]
    statuses = {code for _, code, _ in results}
    assert statuses <= {200, 429, "OK", "RESOURCE_EXHAUSTED"}, results
    assert sum(code in (200, "OK") for _, code, _ in results) == 3, results
    assert sum(code in (429, "RESOURCE_EXHAUSTED") for _, code, _ in results) == 9, results
    assert all(retry == "2" for _, code, retry in rest if code == 429)
    assert all("retry after 2 s" in details for _, code, details in over_grpc if code == "RESOURCE_EXHAUSTED")
    # Exactly one answer each: the server counted 12 more requests, over both transports.
    after = slow.metrics()["aden_requests"]
    counted = sum(after.values()) - sum(before.values())
    assert counted == 12


def grpc_deadlines(server) -> float:
    return sum(
        server.sample("aden_requests", "aden_requests_total", transport="grpc", code=code)
        for code in ("DEADLINE_EXCEEDED", "CANCELLED")
    )


def test_expired_deadline_is_answered_and_never_computed(slow, photos):
    images_before = slow.sample("aden_images", "aden_images_total")
    grpc_before = grpc_deadlines(slow)
    # Already expired on arrival.
    response = post_poses(slow.url, pair(photos), headers={"X-Request-Timeout-Ms": "0"})
    assert response.status_code == 504
    assert response.json()["error"]["code"] == "deadline_exceeded"
    assert "not computed" in response.json()["error"]["message"]
    # Expires in the queue: the batching window is held open, so a deadline that outlasts decoding two photos
    # (1 s, a hundred times what they take) passes while the request waits for its batch, however slow the machine.
    with batches_held(slow):
        response = post_poses(slow.url, pair(photos), headers={"X-Request-Timeout-Ms": "1000"})
        assert response.status_code == 504
        assert "waited for a batch" in response.json()["error"]["message"]
        with grpc.insecure_channel(slow.grpc_target) as channel:
            grpc.channel_ready_future(channel).result(timeout=30)  # connected: the call's 1 s is for the call
            with pytest.raises(grpc.RpcError) as raised:
                pb_grpc.PoseServiceStub(channel).EstimatePoses(grpc_request([d for _, d in pair(photos)]), timeout=1)
        assert raised.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
        # The server counts it DEADLINE_EXCEEDED when it sees the deadline pass in its queue, or CANCELLED when
        # the client's own deadline runs out first; either way it must never reach the model (below).
        assert wait_for(lambda: grpc_deadlines(slow) >= grpc_before + 1)
        assert wait_for(lambda: slow.engine.in_flight == 0)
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


def abandoned(server) -> tuple[float, float]:
    """Requests the server counted as given up by their client: REST 499s and gRPC CANCELLED."""
    counted = server.metrics().get("aden_requests", {})
    return tuple(
        counted.get(("aden_requests_total", (("code", code), ("transport", transport))), 0.0)
        for transport, code in (("rest", "499"), ("grpc", "CANCELLED"))
    )


def test_client_that_disconnects_has_its_work_dropped(slow, photos):
    images_before = slow.sample("aden_images", "aden_images_total")
    rest_before, grpc_before = abandoned(slow)
    # The batching window is held open until both clients are gone, and each client leaves once its request waits
    # in the queue: the order is the test's, however slow the machine. The REST client sends its whole request,
    # then hangs up (a client-side timeout instead may fire before a loaded server has read it).
    with batches_held(slow) as hold:
        with rest_request_sent(slow.url, pair(photos)):
            assert wait_for(lambda: hold.waiting == 1, interval=0.01)
        assert wait_for(lambda: slow.engine.in_flight == 0, interval=0.01)
        with grpc.insecure_channel(slow.grpc_target) as channel:
            call = pb_grpc.PoseServiceStub(channel).EstimatePoses.future(grpc_request([d for _, d in pair(photos)]))
            assert wait_for(lambda: hold.waiting == 1, interval=0.01)
            call.cancel()
        assert wait_for(lambda: abandoned(slow) == (rest_before + 1, grpc_before + 1)), slow.metrics()["aden_requests"]
        assert wait_for(lambda: slow.engine.in_flight == 0)
    assert wait_for(lambda: slow.engine.batcher.depth == 0 and not slow.engine.batcher.busy)
    assert slow.sample("aden_images", "aden_images_total") == images_before, "the model ran a cancelled request"


def test_a_model_error_fails_only_its_batch(slow, photos):
    """Two requests (one per transport) share the failing batch: both get 500 / INTERNAL; the next batch succeeds."""
    predictor = slow.engine.predictor
    real = predictor.predict_prepared
    calls = []

    def fail_once(sets, top_k=5, geometry=None, photos_only=None):
        calls.append(len(sets))
        if len(calls) == 1:
            raise RuntimeError("simulated CUDA out of memory")
        return real(sets, top_k, geometry, photos_only)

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
            both = asyncio.gather(rest, over_grpc())
            try:  # the window is held until both wait in the queue: one batch, however far apart they arrive
                assert await until(lambda: hold.waiting == 2), hold.waiting
            finally:
                hold.release()
            return await both

    predictor.predict_prepared = fail_once
    try:
        with batches_held(slow) as hold:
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
    """18 REST clients that give up and 18 cancelled gRPC calls: no work computed, no task, thread or socket left.

    The batching window is held open throughout, and each round's three clients give up once their requests wait
    in the queue: the server learns that they left before the model could be called, however slow the machine.
    A round ends when the server has counted its three requests (499 / CANCELLED), so none is left to take a
    slot of the next round. (A client that leaves just as its photos' decoding ends:
    test_a_cancel_as_decoding_ends_drops_the_request.)
    """
    # (The test process hosts the server: its threads and sockets are the server's plus this client's.)

    def loop_tasks() -> int:
        async def count() -> int:
            return len(asyncio.all_tasks())

        return asyncio.run_coroutine_threadsafe(count(), slow.server_loop).result(timeout=10)

    import psutil

    process = psutil.Process()
    assert wait_for(lambda: slow.engine.in_flight == 0 and not slow.engine.batcher.busy)
    tasks_before, threads_before, fds_before = loop_tasks(), process.num_threads(), process.num_fds()
    images_before = slow.sample("aden_images", "aden_images_total")
    rest_before, grpc_before = abandoned(slow)

    async def abandon_rest(hold) -> list[bool]:  # 3 at a time: the server admits 3 (the rest would be shed with 429)
        async with httpx.AsyncClient(base_url=slow.url, timeout=60) as client:
            files = [("images", (n, d)) for n, d in pair(photos)]
            posts = [asyncio.ensure_future(client.post("/v1/poses", files=files)) for _ in range(3)]
            queued = await until(lambda: hold.waiting == 3)
            unanswered = [not post.done() for post in posts]
            for post in posts:  # the clients give up: their connections close unanswered
                post.cancel()
            await asyncio.gather(*posts, return_exceptions=True)
            return [queued, *unanswered]

    async def abandon_grpc(hold) -> bool:
        async with grpc.aio.insecure_channel(slow.grpc_target) as channel:
            stub = pb_grpc.PoseServiceStub(channel)
            calls = [stub.EstimatePoses(grpc_request([d for _, d in pair(photos)])) for _ in range(3)]
            queued = await until(lambda: hold.waiting == 3)
            for call in calls:
                call.cancel()
            return queued

    with batches_held(slow) as hold:
        for round_ in range(1, 7):
            assert all(asyncio.run(abandon_rest(hold))), "the three REST requests were not all held, unanswered"
            assert wait_for(lambda n=rest_before + 3 * round_: abandoned(slow)[0] >= n)
            assert wait_for(lambda: slow.engine.in_flight == 0, interval=0.01)
            assert asyncio.run(abandon_grpc(hold)), "the server never held the three gRPC calls"
            assert wait_for(lambda n=grpc_before + 3 * round_: abandoned(slow)[1] >= n)
            assert wait_for(lambda: slow.engine.in_flight == 0, interval=0.01)
    assert abandoned(slow) == (rest_before + 18, grpc_before + 18)
    assert wait_for(lambda: slow.engine.in_flight == 0 and slow.engine.batcher.depth == 0)
    assert wait_for(lambda: loop_tasks() <= tasks_before), (loop_tasks(), tasks_before)
    assert slow.sample("aden_images", "aden_images_total") == images_before, "the model ran abandoned requests"
    assert wait_for(lambda: process.num_fds() <= fds_before + 2), (process.num_fds(), fds_before)
    assert process.num_threads() <= threads_before + 2
    assert post_poses(slow.url, pair(photos)).status_code == 200


class DecodesHeldBack:
    """The engine's decode pool, for one test: each job runs at once (in the server's loop, it takes a few ms) but
    its result is handed over only at `finish()`, so the test knows the loop pass in which decoding ends."""

    def __init__(self) -> None:
        self.jobs: list[tuple[concurrent.futures.Future, object]] = []

    def submit(self, job, *args) -> concurrent.futures.Future:
        future: concurrent.futures.Future = concurrent.futures.Future()
        self.jobs.append((future, job(*args)))
        return future

    def finish(self) -> None:
        for future, result in self.jobs:
            future.set_result(result)
        self.jobs.clear()

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        pass


def test_a_cancel_as_decoding_ends_drops_the_request(slow, photos, monkeypatch):
    """A client that leaves in any loop pass around the end of its photos' decoding: never queued, never computed.
    (asyncio.wait_for of Python < 3.12 dropped such a cancel: service/awaiting.py.)

    The test picks the pass: decodes are handed over at its word (DecodesHeldBack), then it cancels the request's
    task 0, 1, ... passes later, as a disconnect (REST) or a cancelled call (gRPC) does.
    """
    engine = slow.engine
    decodes = DecodesHeldBack()
    monkeypatch.setattr(engine, "_pool", decodes)
    images = [d for _, d in pair(photos)]

    async def cancel_as_decoding_ends(hold, passes: int) -> bool:
        task = asyncio.ensure_future(engine.estimate(PoseQuery(images=images, request_id=f"leaves-{passes}")))
        for _ in range(100):  # the request waits for its decodes
            if len(decodes.jobs) == len(images):
                break
            await asyncio.sleep(0)
        decodes.finish()
        for _ in range(passes):
            await asyncio.sleep(0)
        task.cancel()
        for _ in range(20):
            await asyncio.sleep(0)
        queued = hold.waiting > 0
        task.cancel()  # a request that went on is dropped from the queue now
        with contextlib.suppress(asyncio.CancelledError):
            await task
        return queued

    images_before = slow.sample("aden_images", "aden_images_total")
    with batches_held(slow) as hold:
        queued = [
            asyncio.run_coroutine_threadsafe(cancel_as_decoding_ends(hold, passes), slow.server_loop).result(30)
            for passes in range(8)
        ]
        assert wait_for(lambda: engine.in_flight == 0)
    assert wait_for(lambda: engine.batcher.depth == 0 and not engine.batcher.busy)
    assert slow.sample("aden_images", "aden_images_total") == images_before
    assert not any(queued), f"queued after its client left, by passes between decoding's end and the cancel: {queued}"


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

"""The dynamic batcher alone: gathering counted in images, never splitting, deadlines, cancels, errors."""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time

import pytest

from service.batcher import BatchFailed, DeadlinePassed, DynamicBatcher

# A window or a hold no sleep of a busy machine outlasts: a test that sees it close has found a bug, not a slow host.
LONG_S = 60.0


class DecodeFailed(Exception):
    pass


class Recorder:
    def __init__(self, fail_on: str | None = None, delay_s: float = 0.0) -> None:
        self.batches: list[list[str]] = []
        self.fail_on = fail_on
        self.delay_s = delay_s

    def __call__(self, items):
        self.batches.append(list(items))
        time.sleep(self.delay_s)
        if self.fail_on in items:
            raise RuntimeError(f"cannot compute {self.fail_on}")
        return [item.upper() for item in items]


async def run(batcher, coroutine):
    batcher.start()
    try:
        return await coroutine
    finally:
        await batcher.close()


def test_gathers_up_to_max_images_and_never_splits_a_request():
    model = Recorder()
    batcher = DynamicBatcher(model, max_batch_images=10, max_queue_delay_s=0.2)

    async def scenario():
        sizes = {"a": 4, "b": 2, "c": 4, "d": 3}
        return await asyncio.gather(*(batcher.submit(name, n) for name, n in sizes.items()))

    results = asyncio.run(run(batcher, scenario()))
    assert [output for output, _ in results] == ["A", "B", "C", "D"]
    # 4 + 2 + 4 = 10 images fill the first batch at once (Triton's 4+2+4); d waits for the next.
    assert model.batches == [["a", "b", "c"], ["d"]]
    assert results[0][1].images == 10
    assert results[0][1].requests == 3


def test_a_lone_request_waits_at_most_the_window():
    model = Recorder()
    batcher = DynamicBatcher(model, max_batch_images=32, max_queue_delay_s=0.05)

    async def scenario():
        started = time.monotonic()
        await batcher.submit("x", 2)
        return time.monotonic() - started

    waited = asyncio.run(run(batcher, scenario()))
    assert 0.04 <= waited < 5  # the window, plus whatever a busy machine adds


def test_with_wait_for_incoming_a_lone_request_is_computed_at_once():
    model = Recorder()
    batcher = DynamicBatcher(model, max_batch_images=32, max_queue_delay_s=LONG_S, wait_for_incoming=True)

    async def scenario():
        started = time.monotonic()
        await batcher.submit("x", 2)
        return time.monotonic() - started

    assert asyncio.run(run(batcher, scenario())) < LONG_S / 2  # not the window, however busy the machine


def test_the_window_waits_for_a_request_being_decoded_and_batches_it():
    # "b" is announced (its images are being decoded) before "a" is queued: "a" waits for it, and the two
    # share one batch, long before the window would close (a minute: no sleep of a busy machine outlasts it).
    model = Recorder()
    batcher = DynamicBatcher(model, max_batch_images=32, max_queue_delay_s=LONG_S, wait_for_incoming=True)

    async def scenario():
        started = time.monotonic()
        with batcher.incoming():
            first = asyncio.create_task(batcher.submit("a", 2))
            await asyncio.sleep(0.2)
            assert model.batches == []  # still waiting for b
        await batcher.submit("b", 3)
        await first
        return time.monotonic() - started

    assert asyncio.run(run(batcher, scenario())) < LONG_S / 2
    assert model.batches == [["a", "b"]]


def test_a_request_that_fails_while_decoding_releases_the_window():
    model = Recorder()
    batcher = DynamicBatcher(model, max_batch_images=32, max_queue_delay_s=LONG_S, wait_for_incoming=True)

    async def scenario():
        started = time.monotonic()
        first = asyncio.create_task(batcher.submit("a", 2))
        with contextlib.suppress(DecodeFailed), batcher.incoming():
            await asyncio.sleep(0.1)
            raise DecodeFailed("image 1 could not be decoded")
        await first
        return time.monotonic() - started

    assert asyncio.run(run(batcher, scenario())) < LONG_S / 2
    assert model.batches == [["a"]]


def test_expired_and_cancelled_requests_are_never_computed():
    model = Recorder()
    batcher = DynamicBatcher(model, max_batch_images=32, max_queue_delay_s=0.2)

    async def scenario():
        expired = asyncio.ensure_future(batcher.submit("expired", 2, deadline=time.monotonic() + 0.02))
        cancelled = asyncio.ensure_future(batcher.submit("cancelled", 2))
        kept = asyncio.ensure_future(batcher.submit("kept", 2))
        await asyncio.sleep(0.05)
        cancelled.cancel()
        with pytest.raises(DeadlinePassed):
            await expired
        with pytest.raises(asyncio.CancelledError):
            await cancelled
        with pytest.raises(DeadlinePassed):
            await batcher.submit("late", 2, deadline=time.monotonic() - 1)
        return await kept

    output, stats = asyncio.run(run(batcher, scenario()))
    assert output == "KEPT"
    assert model.batches == [["kept"]]
    assert stats.requests == 1


def test_a_model_error_reaches_its_batch_only():
    model = Recorder(fail_on="poison")
    batcher = DynamicBatcher(model, max_batch_images=4, max_queue_delay_s=0.05)

    async def scenario():
        first = [asyncio.ensure_future(batcher.submit(name, 2)) for name in ("poison", "neighbour")]
        second = asyncio.ensure_future(batcher.submit("later", 2))
        outcomes = await asyncio.gather(*first, second, return_exceptions=True)
        after = await batcher.submit("after", 2)
        return outcomes, after

    (poisoned, neighbour, later), after = asyncio.run(run(batcher, scenario()))
    assert isinstance(poisoned, BatchFailed)
    assert isinstance(neighbour, BatchFailed)
    assert "cannot compute poison" in str(neighbour)
    assert later[0] == "LATER"
    assert after[0] == "AFTER"


def test_outputs_must_match_inputs():
    batcher = DynamicBatcher(lambda items: items[:-1], max_batch_images=8, max_queue_delay_s=0.01)

    async def scenario():
        return await asyncio.gather(batcher.submit("a", 2), batcher.submit("b", 2), return_exceptions=True)

    outcomes = asyncio.run(run(batcher, scenario()))
    assert all(isinstance(o, BatchFailed) and "1 outputs for 2 requests" in str(o) for o in outcomes)


def test_refuses_bad_limits_and_oversized_requests():
    with pytest.raises(ValueError, match="max_batch_images"):
        DynamicBatcher(Recorder(), max_batch_images=0, max_queue_delay_s=0)

    async def scenario():
        batcher = DynamicBatcher(Recorder(), max_batch_images=4, max_queue_delay_s=0)
        with pytest.raises(ValueError, match="exceeds max_batch_images=4"):
            await batcher.submit("big", 5)
        await batcher.close()

    asyncio.run(scenario())


def test_with_incoming_wait_the_window_outlasts_the_delay_for_a_request_being_decoded():
    # The CPU gate's window: "b" takes 0.3 s to decode, longer than the 0.05 s delay, and is still batched with "a".
    model = Recorder()
    batcher = DynamicBatcher(
        model, max_batch_images=32, max_queue_delay_s=0.05, wait_for_incoming=True, incoming_wait_s=LONG_S
    )

    async def scenario():
        with batcher.incoming(3):
            first = asyncio.create_task(batcher.submit("a", 2))
            await asyncio.sleep(0.3)
            assert model.batches == []
        await batcher.submit("b", 3)
        await first

    asyncio.run(run(batcher, scenario()))
    assert model.batches == [["a", "b"]]


def test_the_window_does_not_wait_for_a_request_that_would_not_fit():
    # 8 images queued, 4 on their way, at most 10 a batch: "b" could never join this batch, so "a" goes at once.
    model = Recorder()
    batcher = DynamicBatcher(model, max_batch_images=10, max_queue_delay_s=LONG_S, wait_for_incoming=True)

    async def scenario():
        with batcher.incoming(4):
            started = time.monotonic()
            await batcher.submit("a", 8)
            return time.monotonic() - started

    assert asyncio.run(run(batcher, scenario())) < LONG_S / 2
    assert model.batches == [["a"]]


class LaneRecorder:
    """run_batch(items, wide) for a batcher with lanes: records each call's width and which calls overlapped.

    The first narrow call is held until a second call runs beside it (or LONG_S passed): the overlap the
    batcher allows then happens whatever the threads' start-up takes on a busy machine, and a batcher that ran
    its lanes one at a time would leave it alone (most_at_once 1).
    """

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self.calls: list[tuple[list[str], bool]] = []
        self.running = 0
        self.most_at_once = 0
        self.wide_beside_another = False
        self._changed = threading.Condition()
        self._held_one = False

    def __call__(self, items, wide):
        with self._changed:
            self.calls.append((list(items), wide))
            self.running += 1
            self.most_at_once = max(self.most_at_once, self.running)
            self.wide_beside_another |= wide and self.running > 1
            self._changed.notify_all()
            if not wide and not self._held_one:
                self._held_one = True
                self._changed.wait_for(lambda: self.running > 1, timeout=LONG_S)
        time.sleep(self.delay_s)
        with self._changed:
            self.running -= 1
        return [item.upper() for item in items]


def test_two_lanes_run_batches_side_by_side_narrow_and_a_lone_batch_wide():
    model = LaneRecorder(delay_s=0.15)
    batcher = DynamicBatcher(model, max_batch_images=4, max_queue_delay_s=0.0, lanes=2)

    async def scenario():
        alone = await batcher.submit("alone", 4)  # nothing else anywhere: the whole CPU
        crowd = await asyncio.gather(*(batcher.submit(name, 4) for name in ("a", "b", "c", "d")))
        return alone, crowd

    alone, crowd = asyncio.run(run(batcher, scenario()))
    assert alone[0] == "ALONE"
    assert [output for output, _ in crowd] == ["A", "B", "C", "D"]
    assert model.calls[0] == (["alone"], True)
    assert model.most_at_once == 2  # the crowd's batches overlapped
    assert not model.wide_beside_another  # a wide batch never shares the CPU
    assert any(not wide for _, wide in model.calls[1:])


def test_one_lane_calls_run_batch_with_the_items_only_and_one_at_a_time():
    model = Recorder(delay_s=0.05)
    batcher = DynamicBatcher(model, max_batch_images=2, max_queue_delay_s=0.0)

    async def scenario():
        return await asyncio.gather(*(batcher.submit(name, 2) for name in ("a", "b", "c")))

    results = asyncio.run(run(batcher, scenario()))
    assert [output for output, _ in results] == ["A", "B", "C"]
    assert model.batches == [["a"], ["b"], ["c"]]
    with pytest.raises(ValueError, match="lanes"):
        DynamicBatcher(model, max_batch_images=2, max_queue_delay_s=0.0, lanes=0)

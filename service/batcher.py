"""The dynamic batcher: requests of 2-10 images gathered into one model call, counted in images.

A short deadline loop (Triton's and LitServe's rule): the first waiting request opens a window of
`max_queue_delay_s`; the batch is dispatched when the window closes or when the waiting images
reach `max_batch_images`, whichever comes first. With `wait_for_incoming`, the window also closes
when no other request is on its way (`incoming`: admitted, its images still being decoded): a
request alone is computed at once instead of waiting for one that may never come; under load
requests are always on their way and the window batches them as before. A request is never split.
Requests whose deadline passed, or whose caller went away, are dropped before compute. The model
call runs in one worker thread; its outputs are checked against its inputs, and an error reaches
every request of its batch and nothing else.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from service.awaiting import within
from service.model_thread import THREAD_NAME, model_thread

log = logging.getLogger("aden.batcher")

Item = TypeVar("Item")
Output = TypeVar("Output")


class DeadlinePassed(Exception):
    """The request's deadline passed while it waited: it was never computed."""


class BatchFailed(Exception):
    """The model call of the request's batch raised; the cause is chained."""


@dataclass
class BatchStats:
    """What one model call was: what the request's timing and the metrics report."""

    requests: int
    images: int
    inference_s: float


@dataclass
class _Waiting(Generic[Item, Output]):
    item: Item
    images: int
    deadline: float | None  # time.monotonic() seconds
    future: asyncio.Future[tuple[Output, BatchStats]]
    enqueued: float = field(default_factory=time.monotonic)


class DynamicBatcher(Generic[Item, Output]):
    """`run_batch(items) -> outputs` (same length, same order) behind an async `submit(item)`.

    Hooks (`on_batch`, `on_depth`) are for metrics: they are called guarded, so they cannot fail a
    request.
    """

    def __init__(
        self,
        run_batch: Callable[..., Sequence[Output]],  # (items) with one lane, (items, wide) with two
        max_batch_images: int,
        max_queue_delay_s: float,
        on_batch: Callable[[BatchStats], None] | None = None,
        on_depth: Callable[[int], None] | None = None,
        wait_for_incoming: bool = False,
        incoming_wait_s: float | None = None,
        executor: ThreadPoolExecutor | None = None,
        lanes: int = 1,
    ) -> None:
        if max_batch_images < 1:
            raise ValueError(f"max_batch_images must be >= 1, got {max_batch_images}")
        if max_queue_delay_s < 0:
            raise ValueError(f"max_queue_delay_s must be >= 0, got {max_queue_delay_s}")
        self._run_batch = run_batch
        self.max_batch_images = max_batch_images
        self.max_queue_delay_s = max_queue_delay_s
        self._on_batch = on_batch
        self._on_depth = on_depth
        self._queue: collections.deque[_Waiting[Item, Output]] = collections.deque()
        self._arrived = asyncio.Event()
        # The model's thread (service/model_thread.py), lane 0; the batcher shuts its lanes down on close.
        self.executor = executor or model_thread()
        # lanes > 1: up to that many batches at once, each on a thread of its own, called run_batch(items, wide)
        # (service/engine.py): wide (all intra-op threads) only for a batch alone, narrow (one thread) beside
        # another. On a CPU two one-thread model calls do more a second than one call on two threads (no
        # OpenMP barriers between them; docs/performance.md), and a lone request keeps the whole CPU.
        if lanes < 1:
            raise ValueError(f"lanes must be >= 1, got {lanes}")
        self.lanes = lanes
        self._executors = [self.executor] + [model_thread(f"{THREAD_NAME}-lane{k}") for k in range(1, lanes)]
        self._running: dict[int, bool] = {}  # lane -> whether its batch runs wide
        self._lane_freed = asyncio.Event()
        self._tasks: set[asyncio.Task[None]] = set()
        self._worker: asyncio.Task[None] | None = None
        self.busy = False  # a model call is running
        self.wait_for_incoming = wait_for_incoming
        # With wait_for_incoming, a window waits at least this long for requests on their way that fit (None:
        # max_queue_delay_s only). Their decodes run while the model rests (service/cpu_gate.py), so a batch
        # dispatched before they finish would compute fewer sets and make the next batch wait for the CPU.
        self.incoming_wait_s = incoming_wait_s
        self._incoming: collections.Counter[int] = collections.Counter()  # images of each request on its way

    def other_lanes(self) -> list[ThreadPoolExecutor]:
        """The threads of lanes 1.. (warmed up by the engine before ready)."""
        return self._executors[1:]

    @property
    def depth(self) -> int:
        return len(self._queue)

    def start(self) -> None:
        if self._worker is None:
            self._worker = asyncio.get_running_loop().create_task(self._loop(), name="aden-batcher")

    async def close(self) -> None:
        """Stops the worker; whatever still waits is failed with BatchFailed (call after draining)."""
        if self._worker is not None:
            self._worker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._worker
            self._worker = None
        if self._tasks:  # batches already running finish and answer
            await asyncio.gather(*self._tasks, return_exceptions=True)
        while self._queue:
            waiting = self._queue.popleft()
            if not waiting.future.done():
                waiting.future.set_exception(BatchFailed("the server shut down before this request was computed"))
        for executor in self._executors:
            executor.shutdown(wait=True)

    @contextlib.contextmanager
    def incoming(self, images: int = 1) -> Iterator[None]:
        """Announces a request of `images` that will be submitted when they are decoded: the window waits for it."""
        self._incoming[images] += 1
        try:
            yield
        finally:
            self._incoming[images] -= 1
            if not self._incoming[images]:
                del self._incoming[images]
            self._arrived.set()  # the loop re-checks: the last one on its way may have failed

    async def submit(self, item: Item, images: int, deadline: float | None = None) -> tuple[Output, BatchStats]:
        """Waits for `item`'s output. Cancelling the caller drops the item if it is not computed yet."""
        if images > self.max_batch_images:
            raise ValueError(f"a request of {images} images exceeds max_batch_images={self.max_batch_images}")
        if deadline is not None and time.monotonic() >= deadline:
            raise DeadlinePassed("the deadline passed before the request was queued")
        future: asyncio.Future[tuple[Output, BatchStats]] = asyncio.get_running_loop().create_future()
        self._queue.append(_Waiting(item, images, deadline, future))
        self._depth_changed()
        self._arrived.set()
        timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
        try:
            # A timeout or a cancel of the caller cancels the future: the loop then skips the item.
            return await within(future, timeout)
        except asyncio.TimeoutError as error:
            raise DeadlinePassed("the deadline passed while the request waited for a batch") from error

    def _depth_changed(self) -> None:
        if self._on_depth is not None:
            try:
                self._on_depth(len(self._queue))
            except Exception:  # a metrics hook never fails a request
                log.exception("queue depth hook failed")

    def _prune(self) -> None:
        """Drops cancelled requests and fails expired ones, from anywhere in the queue."""
        now = time.monotonic()
        kept: collections.deque[_Waiting[Item, Output]] = collections.deque()
        for waiting in self._queue:
            if waiting.future.done():
                continue
            if waiting.deadline is not None and now >= waiting.deadline:
                waiting.future.set_exception(DeadlinePassed("the deadline passed while the request waited"))
                continue
            kept.append(waiting)
        if len(kept) != len(self._queue):
            self._queue = kept
            self._depth_changed()

    def _take_batch(self) -> list[_Waiting[Item, Output]]:
        batch, images = [], 0
        while self._queue and images + self._queue[0].images <= self.max_batch_images:
            waiting = self._queue.popleft()
            if waiting.future.done():  # cancelled since the last prune
                continue
            batch.append(waiting)
            images += waiting.images
        self._depth_changed()
        return batch

    async def _gather(self) -> None:
        """Returns when the queue holds a batch to dispatch: full, or its window closed."""
        while True:
            self._prune()
            if not self._queue:
                self._arrived.clear()
                await self._arrived.wait()
                continue
            waiting_images = sum(w.images for w in self._queue)
            window = self.max_queue_delay_s
            if self.wait_for_incoming:
                fitting = [n for n in self._incoming if waiting_images + n <= self.max_batch_images]
                if not fitting:  # nothing on its way, or nothing that would fit this batch
                    return
                window = max(window, self.incoming_wait_s or 0.0)
            remaining = self._queue[0].enqueued + window - time.monotonic()
            if waiting_images >= self.max_batch_images or remaining <= 0:
                return
            self._arrived.clear()
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._arrived.wait(), remaining)

    async def _loop(self) -> None:
        while True:
            await self._gather()
            lane = await self._free_lane()
            batch = self._take_batch()
            if not batch:
                continue
            # Wide: the batch has the cores to itself (nothing else running, waiting or on its way), so it runs
            # with every intra-op thread; otherwise it runs narrow, one thread, beside the other lane.
            wide = self.lanes == 1 or (not self._running and not self._queue and not self._incoming)
            self._running[lane] = wide
            self.busy = True
            task = asyncio.get_running_loop().create_task(self._compute(lane, batch, wide))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)
            if self.lanes == 1:
                await task  # one lane: the next batch is gathered once this one is done, as it always was

    async def _free_lane(self) -> int:
        """The lane the next batch runs on, once one is free: none while a wide batch runs (it holds the cores);
        lane 0 first (the model's loading thread, the only one that runs wide)."""
        while True:
            if not any(self._running.values()):
                free = [lane for lane in range(self.lanes) if lane not in self._running]
                if free:
                    return free[0]
            self._lane_freed.clear()
            await self._lane_freed.wait()

    async def _compute(self, lane: int, batch: list[_Waiting[Item, Output]], wide: bool) -> None:
        loop = asyncio.get_running_loop()
        started = time.monotonic()
        items = [w.item for w in batch]
        try:
            call = (lambda: self._run_batch(items)) if self.lanes == 1 else (lambda: self._run_batch(items, wide))
            outputs = await loop.run_in_executor(self._executors[lane], call)
            if len(outputs) != len(batch):
                raise RuntimeError(f"the model returned {len(outputs)} outputs for {len(batch)} requests")
        except Exception as error:
            log.exception("model call failed for a batch of %d requests", len(batch))
            for waiting in batch:
                if not waiting.future.done():
                    failure = BatchFailed(f"the model failed on this request's batch: {error}")
                    failure.__cause__ = error
                    waiting.future.set_exception(failure)
            return
        finally:
            del self._running[lane]
            self.busy = bool(self._running)
            self._lane_freed.set()
            self._arrived.set()  # a waiting batch may go now
        stats = BatchStats(len(batch), sum(w.images for w in batch), time.monotonic() - started)
        if self._on_batch is not None:
            try:
                self._on_batch(stats)
            except Exception:
                log.exception("batch hook failed")
        for waiting, output in zip(batch, outputs, strict=True):
            if not waiting.future.done():
                waiting.future.set_result((output, stats))

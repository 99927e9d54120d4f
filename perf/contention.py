"""Why a batch is slower inside the server than alone: the model call beside the work a server also does.

One batch of the served model (the load test's c=16 batch: `sets` sets of the request's JPEGs) timed
alone, and while the pool decodes the next batch's JPEGs, with the decode threads at the model's
priority and at a low one (the service's default, ADEN_PREPROCESS_NICE); also decode-then-forward in
turn, and the forward beside a thread that keeps part of one core busy in C code that releases the GIL
(so a slowdown there is the cores, not the GIL). Rows alternate round by round, so a change in the
machine's load hits every row alike.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import torch

from model.inference import PosePredictor
from model.preprocess import stack_crops
from perf.stats import summarise_ms

BUSY_SHARE = 0.3  # of one core, for the GIL-free busy thread
_BUSY_PERIOD_S = 0.002


class _BusyThread:
    """Keeps one core busy `share` of the time with hashing (hashlib releases the GIL on large inputs)."""

    def __init__(self, share: float) -> None:
        self.share = share
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        blob = b"\0" * (1 << 16)
        while not self._stop.is_set():
            started = time.perf_counter()
            while time.perf_counter() - started < _BUSY_PERIOD_S * self.share:
                hashlib.sha256(blob).digest()
            time.sleep(_BUSY_PERIOD_S * (1 - self.share))

    def __enter__(self) -> _BusyThread:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def contention(
    predictor: PosePredictor, jpegs: Sequence[bytes], sets: int, workers: int, repeats: int, max_seconds: float
) -> dict:
    from service.decode_threads import init_decode_thread
    from service.decoding import prepare_image

    size = predictor.config.image_size
    batch_jpegs = list(jpegs) * sets
    pools = {nice: ThreadPoolExecutor(workers, initializer=init_decode_thread, initargs=(nice,)) for nice in (0, 19)}

    def submit_decodes(nice: int) -> list:
        return [pools[nice].submit(prepare_image, d, None, size, 10**9, i) for i, d in enumerate(batch_jpegs)]

    prepared = [f.result() for f in submit_decodes(0)][: len(jpegs)]
    one_set = (stack_crops([c for c, *_ in prepared]), stack_crops([p for _, p, _ in prepared]))

    def forward() -> float:
        started = time.perf_counter()
        predictor.predict_prepared([one_set] * sets)
        return time.perf_counter() - started

    def decode(nice: int) -> float:
        started = time.perf_counter()
        for future in submit_decodes(nice):
            future.result()
        return time.perf_counter() - started

    def overlapped(nice: int) -> Callable[[], tuple[float, float]]:
        def run() -> tuple[float, float]:
            started = time.perf_counter()
            futures = submit_decodes(nice)
            forward_s = forward()
            for future in futures:
                future.result()
            return time.perf_counter() - started, forward_s

        return run

    def alone() -> tuple[float, float]:
        forward_s = forward()
        return forward_s, forward_s

    def decode_alone() -> tuple[float, float]:
        return decode(0), 0.0

    def serial() -> tuple[float, float]:
        started = time.perf_counter()
        decode(0)
        forward_s = forward()
        return time.perf_counter() - started, forward_s

    def beside_busy() -> tuple[float, float]:
        with _BusyThread(BUSY_SHARE):
            forward_s = forward()
        return forward_s, forward_s

    cases: dict[str, Callable[[], tuple[float, float]]] = {
        "forward alone": alone,
        "decode alone (the pool, no forward)": decode_alone,
        "decode, then forward": serial,
        "forward and decode at once, decode at the model's priority": overlapped(0),
        "forward and decode at once, decode at nice 19 (served)": overlapped(19),
        f"forward beside a GIL-free thread busy {BUSY_SHARE:.0%} of one core": beside_busy,
    }
    for run in cases.values():  # warm-up: oneDNN primitives, pool threads
        run()
    spans: dict[str, list[float]] = {name: [] for name in cases}
    forwards: dict[str, list[float]] = {name: [] for name in cases}
    started = time.perf_counter()
    try:
        for _ in range(repeats):
            for name, run in cases.items():
                span, forward_s = run()
                spans[name].append(span)
                forwards[name].append(forward_s)
            if time.perf_counter() - started > max_seconds * len(cases):
                break
    finally:
        for pool in pools.values():
            pool.shutdown()
    images = sets * len(jpegs)
    rows = []
    for name in cases:
        span = summarise_ms(spans[name])
        row = {"case": name, "span": span, "images_per_s": images / (span["median_ms"] / 1000)}
        if any(forwards[name]):
            row["forward"] = summarise_ms(forwards[name])
        rows.append(row)
    return {
        "sets": sets,
        "views": len(jpegs),
        "images": images,
        "workers": workers,
        "busy_share": BUSY_SHARE,
        "threads": torch.get_num_threads(),
        "precision": predictor.precision,
        "rows": rows,
    }

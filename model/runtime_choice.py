"""`runtime auto`'s last step: the CPU's flags allow ONNX Runtime; it is kept only if it is measured faster.

Both runtimes give the same poses (tests/test_onnx_runtime.py), so the choice is one of speed alone, and speed is
what a flag cannot tell: on the AVX2-only AMD EPYC ONNX Runtime won (61.6 against 68.0 ms for 9 images idle),
but a different CPU, ORT build or torch release can reverse it. The calls alternate, so a host that slows
down in the middle slows both.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping

ROUNDS = 3


def faster_runtime(
    calls: Mapping[str, Callable[[], object]], rounds: int = ROUNDS, clock: Callable[[], float] = time.perf_counter
) -> tuple[str, dict[str, float]]:
    """The name of the fastest call (median over `rounds` alternated calls, after one warm-up call each) and
    each call's median in ms. Ties go to the first named."""
    for call in calls.values():  # warm-up: oneDNN primitives, ORT's first-run allocations
        call()
    samples: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(rounds):
        for name, call in calls.items():
            started = clock()
            call()
            samples[name].append((clock() - started) * 1000)
    medians = {name: statistics.median(values) for name, values in samples.items()}
    return min(medians, key=medians.__getitem__), medians

"""The fastest of several calls, alternated: the service's measured choice among runtimes and precisions
(model/measured_choice.py), and `runtime auto` with an explicit precision, where the CPU's flags allow ONNX Runtime
and it is kept only if it is measured faster than torch (model/inference.py).

Both fp32 runtimes give the same poses (tests/test_onnx_runtime.py), so that choice is one of speed alone, and speed is
what a flag cannot tell: on the AVX2-only AMD EPYC ONNX Runtime won (61.6 against 68.0 ms for 9 images idle),
but a different CPU, ORT build or torch release can reverse it. The calls alternate, so a host that slows
down in the middle slows both.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Hashable, Mapping
from typing import TypeVar

ROUNDS = 3
Name = TypeVar("Name", bound=Hashable)  # a runtime's name, or (model/measured_choice.py) a candidate and set size


def faster_runtime(
    calls: Mapping[Name, Callable[[], object]], rounds: int = ROUNDS, clock: Callable[[], float] = time.perf_counter
) -> tuple[Name, dict[Name, float]]:
    """The name of the fastest call (median over `rounds` alternated calls, after one warm-up call each) and
    each call's median in ms. Ties go to the first named."""
    for call in calls.values():  # warm-up: oneDNN primitives, ORT's first-run allocations
        call()
    samples: dict[Name, list[float]] = {name: [] for name in calls}
    for _ in range(rounds):
        for name, call in calls.items():
            started = clock()
            call()
            samples[name].append((clock() - started) * 1000)
    medians = {name: statistics.median(values) for name, values in samples.items()}
    return min(medians, key=medians.__getitem__), medians

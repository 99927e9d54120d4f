"""Timing, percentiles, FLOP counts and the matmul roofline: the measuring tools of `aden bench` and `aden loadtest`.

Times are wall-clock (time.perf_counter) of whole calls; a timing loop is bounded both in repetitions
and in seconds, so a slow configuration (the paper preset on 2 cores) cannot stall a run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import torch

PERCENTILES = (50, 90, 95, 99)


def percentile(values: Sequence[float], q: float) -> float:
    """The q-th percentile (0..100) with linear interpolation between closest ranks (numpy's default)."""
    if not values:
        return math.nan
    if not 0 <= q <= 100:
        raise ValueError(f"percentile q must be in 0..100, got {q}")
    ordered = sorted(values)
    rank = (len(ordered) - 1) * q / 100
    low, high = math.floor(rank), math.ceil(rank)
    return ordered[low] + (ordered[high] - ordered[low]) * (rank - low)


def summarise_ms(seconds: Sequence[float]) -> dict[str, float]:
    """Samples in seconds -> {samples, median_ms, p90_ms, mean_ms, min_ms} (NaN when empty)."""
    ms = [1000 * s for s in seconds]
    return {
        "samples": len(ms),
        "median_ms": percentile(ms, 50),
        "p90_ms": percentile(ms, 90),
        "mean_ms": sum(ms) / len(ms) if ms else math.nan,
        "min_ms": min(ms) if ms else math.nan,
    }


def time_calls(
    fn: Callable[[], object], warmup: int = 2, repeats: int = 10, max_seconds: float = 10.0, min_repeats: int = 3
) -> list[float]:
    """Seconds per call of `fn`, after `warmup` untimed calls; at most `repeats` calls or `max_seconds`,
    at least `min_repeats` (or `repeats` if smaller)."""
    for _ in range(warmup):
        fn()
    samples: list[float] = []
    started = time.perf_counter()
    while len(samples) < repeats:
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
        if len(samples) >= min(min_repeats, repeats) and time.perf_counter() - started > max_seconds:
            break
    return samples


def time_alternating(
    fns: dict[str, Callable[[], object]], warmup: int = 2, repeats: int = 10, max_seconds: float = 10.0
) -> dict[str, list[float]]:
    """Seconds per call of each of `fns`, called round-robin (one call of each per round), so a change in the
    machine's load hits every one of them alike; at most `repeats` rounds or `max_seconds` per function."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    samples: dict[str, list[float]] = {name: [] for name in fns}
    started = time.perf_counter()
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            samples[name].append(time.perf_counter() - t0)
        if time.perf_counter() - started > max_seconds * len(fns):
            break
    return samples


def count_flops(fn: Callable[[], object]) -> int:
    """Floating-point operations of one call of `fn` (matmuls and convolutions; 2 per multiply-add), counted by
    torch.utils.flop_counter.FlopCounterMode. Elementwise operations are not counted: a lower bound."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return int(counter.get_total_flops())


def matmul_roofline(dtype: torch.dtype, size: int = 2048, repeats: int = 8, max_seconds: float = 5.0) -> dict:
    """Achieved GFLOP/s of a dense size^3 matmul in `dtype` (the best of the timed calls): what this CPU's
    kernels reach on the friendliest workload, the ceiling a model's GFLOP/s is compared with."""
    a = torch.randn(size, size).to(dtype)
    b = torch.randn(size, size).to(dtype)
    with torch.inference_mode():
        samples = time_calls(lambda: torch.mm(a, b), warmup=2, repeats=repeats, max_seconds=max_seconds)
    flops = 2 * size**3
    return {
        "dtype": str(dtype).removeprefix("torch."),
        "size": size,
        "gflops_best": flops / min(samples) / 1e9,
        "gflops_median": flops / percentile(samples, 50) / 1e9,
        "threads": torch.get_num_threads(),
    }

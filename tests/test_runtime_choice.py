"""runtime auto's measured choice (model/runtime_choice.py), on a clock the test controls."""

from __future__ import annotations

import pytest

from model.runtime_choice import faster_runtime


class SteppedClock:
    """Time moves only when a call says how long it took."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def call_taking(self, *milliseconds: float):
        durations = iter(milliseconds)

        def call() -> None:
            self.now += next(durations) / 1000

        return call


def test_the_lower_median_wins_and_the_warm_up_is_not_counted():
    clock = SteppedClock()
    calls = {
        "onnxruntime": clock.call_taking(500.0, 60.0, 70.0, 65.0),  # a slow first call: ORT's first allocations
        "torch": clock.call_taking(900.0, 50.0, 200.0, 55.0),  # one slow outlier among the timed calls
    }
    choice, medians = faster_runtime(calls, rounds=3, clock=clock)
    assert choice == "torch"
    assert medians == pytest.approx({"onnxruntime": 65.0, "torch": 55.0})


def test_a_tie_goes_to_the_first_named():
    clock = SteppedClock()
    calls = {"onnxruntime": clock.call_taking(1.0, 5.0), "torch": clock.call_taking(1.0, 5.0)}
    assert faster_runtime(calls, rounds=1, clock=clock)[0] == "onnxruntime"

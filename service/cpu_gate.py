"""Decoding between model calls, not during them: a readers-writer gate over the CPU.

The model's intra-op threads run as one OpenMP team on every core; each op waits for its slowest thread. A decode
thread that takes a core in the middle of a model call stalls the op on that core, and with it the whole team, so
decoding beside the model costs the model more than the decode's own CPU time (docs/performance.md, contention).
Under load the model hardly ever rests, so nice values alone cannot give the decodes their own time. With the gate
the model call holds the CPU alone: decodes wait while it runs and fill the gap before the next one (the batcher
waits for incoming requests' decodes anyway, service/batcher.py). A waiting model call goes first: new decodes
queue behind it, the ones already running finish. With nothing to compute the gate is open and decodes run at once.
Only wide calls (every intra-op thread) take the gate: narrow ones (one thread, two lanes side by side under load,
service/batcher.py) have no team to stall, so decodes run beside them.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator


class CpuGate:
    def __init__(self) -> None:
        self._changed = threading.Condition()
        self._decoding = 0  # decode jobs inside the gate
        self._model_waiting = 0
        self._model_running = False

    @contextlib.contextmanager
    def decode(self) -> Iterator[None]:
        """Around one decode job, in a decode thread: waits while a model call runs or waits to run."""
        with self._changed:
            self._changed.wait_for(lambda: not self._model_running and not self._model_waiting)
            self._decoding += 1
        try:
            yield
        finally:
            with self._changed:
                self._decoding -= 1
                self._changed.notify_all()

    @contextlib.contextmanager
    def model(self) -> Iterator[None]:
        """Around one model call, in the model thread: waits for the decodes already running, then holds the CPU."""
        with self._changed:
            self._model_waiting += 1
            self._changed.wait_for(lambda: self._decoding == 0)
            self._model_waiting -= 1
            self._model_running = True
        try:
            yield
        finally:
            with self._changed:
                self._model_running = False
                self._changed.notify_all()

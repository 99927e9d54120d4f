"""The load test's own reference: the served model in this process, measured just before and after a level.

On a shared machine the speed drifts by tens of percent within minutes, so a ratio of a load level to a
bench figure taken minutes earlier mixes the service's overhead with the drift. Here the model the server
runs (the same `aden serve` flags and ADEN_* environment, service/server.py: load_model) is timed in the load
generator's process, with the server idle, right before and right after the level (perf/suites.py:
service_reference: the request's JPEGs decoded in a pool, then one model call; 1..max_sets sets per call).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from perf import suites


class ServedReference:
    def __init__(self, serve_flags: Sequence[str], jpegs: Sequence[bytes], repeats: int = 10) -> None:
        from service.cli import settings_from_flags
        from service.server import load_model

        self.settings = settings_from_flags(list(serve_flags))
        torch.set_num_threads(self.settings.resolved_threads())
        self.predictor, _ = load_model(self.settings)
        self.jpegs = list(jpegs)
        self.repeats = repeats

    def measure(self, max_sets: int) -> dict:
        workers = self.settings.resolved_preprocess_workers()
        return suites.service_reference(self.predictor, self.jpegs, workers, self.repeats, 5.0, max_sets)

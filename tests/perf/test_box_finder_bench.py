"""`aden box-finder-bench`'s in-process part at a toy size: it prepares the photos both ways through the service's
own decode path and reports what the finder adds. No timed assertions: the goal is judged by the benchmark."""

from __future__ import annotations

import pytest
import torch

from model.aden import ADen
from model.checkpoint import SHIPPED_FINDER, save_checkpoint
from model.config import tiny

pytest.importorskip("skimage")  # the bench's real photos (perf/photos.py)


def test_the_bench_prepares_both_ways_and_reports_the_finders_share(tmp_path):
    from perf.box_finder_bench import PHOTOS, bench

    torch.manual_seed(0)
    checkpoint = save_checkpoint(tmp_path / "tiny.safetensors", ADen(tiny().model))
    figures = bench(SHIPPED_FINDER, checkpoint, rounds=1)
    assert figures["photos"] == PHOTOS
    found, sent = figures["prepare_ms_median"]["found"], figures["prepare_ms_median"]["sent"]
    assert found > 0
    assert sent > 0
    assert figures["finder_ms_median"] == pytest.approx(found - sent)
    assert figures["finder_share_of_forward"] == pytest.approx(
        found / figures["forward_ms_median"] - sent / figures["forward_ms_median"]
    )
    assert figures["decode_threads"] >= 1
    assert figures["finder_runtime"] in ("onnxruntime", "torch")

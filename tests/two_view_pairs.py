"""Pairs (image 1, image i) with known geometry, made without photos: what the predictor's geometry hook is
tested with (no OpenCV at import, so test modules that skip without it can still import this one)."""

from __future__ import annotations

import numpy as np


def synthetic_pair(rotation: np.ndarray, translation, count: int = 200, focal: float = 500.0, seed: int = 3):
    """The PairGeometry of `count` exact matches of points in front of both cameras (X_b = R X_a + t)."""
    from model.two_view.epipolar import PairGeometry

    points = np.random.default_rng(seed).uniform([-1.0, -1.0, 4.0], [1.0, 1.0, 8.0], (count, 3))
    seen = points @ np.asarray(rotation).T + np.asarray(translation)
    translation = np.asarray(translation, np.float64)
    return PairGeometry(
        points / points[:, 2:], seen / seen[:, 2:], rotation, translation / np.linalg.norm(translation), count, focal
    )


def untrusted_pair():
    """A pair whose photos share too few matches: no rotation, a flat geometric term."""
    from model.two_view.epipolar import PairGeometry

    return PairGeometry(np.zeros((0, 3)), np.zeros((0, 3)), None, None, 4)


def small_predictor(counts=(2, 3)):
    """An untrained ADen at 64 px with 50 hypotheses, and one set of random uint8 crops per count in `counts`."""
    import torch

    from model.aden import ADen
    from model.config import cpu
    from model.inference import PosePredictor

    torch.manual_seed(0)
    model = ADen(cpu().model.replace(pretrained_backbone=False, image_size=64, num_hypotheses=50)).eval()
    generator = torch.Generator().manual_seed(4)
    sets = [
        (torch.randint(0, 256, (n, 3, 64, 64), dtype=torch.uint8, generator=generator), torch.rand(n, 3))
        for n in counts
    ]
    return PosePredictor(model), sets

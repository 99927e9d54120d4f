"""Seeded model inputs for timing: what both the adopted path's suites and the alternatives feed the model."""

from __future__ import annotations

import torch

from model.config import ModelConfig


def random_set(config: ModelConfig, views: int, sets: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """(sets, views, 3, S, S) crops and (sets, views, 3) crop parameters, seeded."""
    generator = torch.Generator().manual_seed(views)
    size = config.image_size
    images = torch.randn(sets, views, 3, size, size, generator=generator)
    params = torch.tensor([0.0, 0.0, 2.0]).expand(sets, views, 3).clone()
    return images, params

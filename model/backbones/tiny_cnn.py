"""A four-layer CNN for tests and toy tasks: trains in seconds on a CPU."""

from __future__ import annotations

import torch
from torch import nn

FEATURE_DIM = 128


class TinyCNN(nn.Module):
    """(B, 3, H, W) -> (B, 128). GroupNorm keeps images of a batch independent."""

    def __init__(self, widths: tuple[int, ...] = (32, 64, 96, FEATURE_DIM)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        inp = 3
        for width in widths:
            layers += [nn.Conv2d(inp, width, 3, stride=2, padding=1), nn.GroupNorm(8, width), nn.GELU()]
            inp = width
        self.body = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x).mean(dim=(2, 3))

"""A small CNN for tests and toy tasks: trains in seconds on a CPU."""

from __future__ import annotations

import torch
from torch import nn

FEATURE_DIM = 128


class TinyCNN(nn.Module):
    """(B, 3, H, W) -> (B, 128). GroupNorm keeps images of a batch independent.

    The last map (4 x 4 cells for 32 px input) is flattened, not averaged: with so few layers, global
    average pooling would throw away where things are in the image, which is what a pose is read from.
    """

    def __init__(self, widths: tuple[int, ...] = (32, 64, 64), cells: int = 4) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        inp = 3
        for width in widths:
            layers += [nn.Conv2d(inp, width, 3, stride=2, padding=1), nn.GroupNorm(8, width), nn.GELU()]
            inp = width
        self.body = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(cells), nn.Flatten())
        self.head = nn.Linear(inp * cells * cells, FEATURE_DIM)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(x))

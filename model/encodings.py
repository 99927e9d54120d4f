"""Harmonic (sin/cos) embeddings: how crop parameters and pose hypotheses enter the network."""

from __future__ import annotations

import torch
from torch import nn


class HarmonicEmbedding(nn.Module):
    """(..., D) -> (..., D * 2 * n_frequencies [+ D]): sin and cos of x * 2^k for k = 0..n-1.

    RelPose++'s crop encoding uses 8 frequencies and no raw input (3 crop numbers -> 48 values).
    """

    def __init__(self, n_frequencies: int, include_input: bool = False) -> None:
        super().__init__()
        self.register_buffer("frequencies", 2.0 ** torch.arange(n_frequencies, dtype=torch.float32), persistent=False)
        self.include_input = include_input

    def output_dim(self, input_dim: int) -> int:
        return input_dim * 2 * len(self.frequencies) + (input_dim if self.include_input else 0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scaled = (x.unsqueeze(-1) * self.frequencies.to(x.dtype)).flatten(-2)  # (..., D * n)
        parts = [scaled.sin(), scaled.cos()] + ([x] if self.include_input else [])
        return torch.cat(parts, dim=-1)


def mlp(dims: list[int], activation: type[nn.Module] = nn.GELU) -> nn.Sequential:
    """Linear layers of the given widths with `activation` between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (inp, out) in enumerate(zip(dims[:-1], dims[1:], strict=True)):
        layers.append(nn.Linear(inp, out))
        if i < len(dims) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)

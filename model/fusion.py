"""Multi-view fusion: a transformer over the N image tokens of each set, G = t(F_1, ..., F_N)."""

from __future__ import annotations

import torch
from torch import nn

from model.config import ModelConfig


def encoder_layer(config: ModelConfig) -> nn.TransformerEncoderLayer:
    """One pre-norm (as RelPose++'s transformer) GELU layer of the fusion's width."""
    return nn.TransformerEncoderLayer(
        config.d_model,
        config.heads,
        config.ffn_dim,
        config.dropout,
        activation="gelu",
        batch_first=True,
        norm_first=True,
    )


class FusionTransformer(nn.Module):
    """Per-image tokens (B, N, in_dim) + valid mask (B, N) -> fused features G (B, N, d_model).

    A learned reference-frame encoding is added to image 1 only, designating it as the canonical
    frame (ADen; RelPose++ used a sinusoidal index table instead). The key-padding mask keeps the
    padded slots of short sets out of every attention, so one batch can hold sets of different N.
    """

    def __init__(self, config: ModelConfig, in_dim: int) -> None:
        super().__init__()
        self.input_proj = nn.Linear(in_dim, config.d_model)
        self.reference_encoding = nn.Parameter(torch.randn(config.d_model) * 0.02)
        self.encoder = nn.TransformerEncoder(encoder_layer(config), config.depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(config.d_model)

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        x = self.input_proj(tokens)  # (B, N, D)
        is_reference = torch.zeros(x.shape[1], 1, dtype=x.dtype, device=x.device)
        is_reference[0] = 1.0
        x = x + is_reference * self.reference_encoding
        x = self.encoder(x, src_key_padding_mask=~mask)
        return self.norm(x)

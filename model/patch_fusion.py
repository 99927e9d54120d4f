"""Multi-view fusion over patch tokens: the views are compared part by part, not as one vector each.

The paper's fusion (model/fusion.py) sees each image as one average-pooled vector, and average pooling of
frozen ImageNet features barely tells a view from its mirror image (docs/pooling_probe.md). Here each image
enters as its backbone map's patches (a learned 2D position each) plus a camera token that carries the crop
encoding, and the layers alternate between attention within each image and attention across the whole set
(as VGGT's alternating attention), so a patch can find the same part of the object in another view. The camera
token of each image, after fusion, is that image's feature G_i for the generator and the discriminator.
"""

from __future__ import annotations

import torch
from torch import nn

from model.config import ModelConfig
from model.fusion import encoder_layer


class PatchFusion(nn.Module):
    """Patch features (B, N, T, C), crop encodings (B, N, E), valid mask (B, N) -> fused features G (B, N, d_model).

    `config.depth` is the number of (within-image, across-set) layer pairs. Padded images attend only among
    their own tokens in the within-image layers and are masked out of every across-set attention, so the real
    images' outputs never depend on them.
    """

    def __init__(self, config: ModelConfig, in_channels: int, crop_dim: int) -> None:
        super().__init__()
        tokens = config.feature_map_side**2
        self.input_proj = nn.Linear(in_channels, config.d_model)
        self.position = nn.Parameter(torch.randn(tokens, config.d_model) * 0.02)
        self.camera_token = nn.Parameter(torch.randn(config.d_model) * 0.02)
        self.crop_proj = nn.Linear(crop_dim, config.d_model)
        self.reference_encoding = nn.Parameter(torch.randn(config.d_model) * 0.02)
        self.frame_layers = nn.ModuleList([encoder_layer(config) for _ in range(config.depth)])
        self.set_layers = nn.ModuleList([encoder_layer(config) for _ in range(config.depth)])
        self.norm = nn.LayerNorm(config.d_model)

    def forward(self, patches: torch.Tensor, crop_encoding: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        batch, views, tokens, _ = patches.shape
        x = self.input_proj(patches) + self.position  # (B, N, T, D)
        camera = (self.camera_token + self.crop_proj(crop_encoding)).unsqueeze(2)  # (B, N, 1, D)
        x = torch.cat([camera, x], dim=2)  # (B, N, T + 1, D)
        is_reference = torch.zeros(views, 1, 1, dtype=x.dtype, device=x.device)
        is_reference[0] = 1.0
        x = x + is_reference * self.reference_encoding
        width = x.shape[-1]
        padding = (~mask).repeat_interleave(tokens + 1, dim=1)  # (B, N (T + 1))
        for frame_layer, set_layer in zip(self.frame_layers, self.set_layers, strict=True):
            x = frame_layer(x.reshape(batch * views, tokens + 1, width))
            x = set_layer(x.reshape(batch, views * (tokens + 1), width), src_key_padding_mask=padding)
            x = x.reshape(batch, views, tokens + 1, width)
        return self.norm(x[:, :, 0])

"""The ADen network: shared backbone and fusion transformer, then the pose generator and discriminator."""

from __future__ import annotations

import torch
from torch import nn

from model.backbones import build_backbone
from model.config import ModelConfig
from model.discriminator import PoseDiscriminator
from model.encodings import HarmonicEmbedding
from model.fusion import FusionTransformer
from model.generator import Hypotheses, PoseGenerator


class ADen(nn.Module):
    """Sets of images -> M pose hypotheses per image and a logit for each.

    Inputs (B sets, padded to N images):
        images       (B, N, 3, S, S) crops, ImageNet-normalised (model/preprocess.py)
        crop_params  (B, N, 3) where each crop lies in its photo (RelPose++ encoding)
        mask         (B, N) bool, True for real images; None when every set has N images
    `forward` returns predictions only (training losses live in model/criterion.py):
        pred_quaternions (B, N, M, 4), pred_rotations (B, N, M, 3, 3), pred_translations (B, N, M, 3),
        pred_logits (B, N, M), pred_log_scales (B, N, M) or None, and features G (B, N, D).
    Padded slots hold garbage and must be ignored through `mask`; real slots never depend on them.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.backbone = build_backbone(config)
        self.crop_encoding = HarmonicEmbedding(config.crop_frequencies)
        self.fusion = FusionTransformer(config, config.feature_dim + config.crop_encoding_dim)
        self.generator = PoseGenerator(config)
        self.discriminator = PoseDiscriminator(config)

    def encode(
        self, images: torch.Tensor, crop_params: torch.Tensor, mask: torch.Tensor, start_block: int = 0
    ) -> torch.Tensor:
        """Fused per-image features G (B, N, D).

        With start_block = k > 0, `images` are cached backbone stem maps (B, N, C, h, w), the output of
        `backbone.stem(crops, k)`, and only the rest of the backbone runs (frozen-stem training).
        """
        batch, views = images.shape[:2]
        # Only real images go through the backbone: padding costs nothing and cannot leak.
        real = images[mask]
        features = self.backbone(real, start_block) if start_block else self.backbone(real)  # (V, F)
        tokens = features.new_zeros(batch, views, features.shape[-1])
        tokens[mask] = features
        return self.fuse(tokens, crop_params, mask)

    def fuse(self, image_features: torch.Tensor, crop_params: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Backbone features (B, N, F) of each image, with its crop, -> fused features G (B, N, D).

        Each image's backbone feature depends on that image alone, so an evaluation that meets a frame in
        many sets computes it once and starts here.
        """
        tokens = torch.cat([image_features, self.crop_encoding(crop_params.to(image_features.dtype))], dim=-1)
        return self.fusion(tokens, mask)

    def score(self, features: torch.Tensor, hypotheses: Hypotheses) -> torch.Tensor:
        """Discriminator logits (B, N, K) for any K poses per image."""
        return self.discriminator(features, hypotheses.rotations, hypotheses.translations)

    def heads(self, features: torch.Tensor) -> dict[str, torch.Tensor | None]:
        """Fused features G (B, N, D) -> the prediction dict of `forward`."""
        hypotheses = self.generator(features)
        # The discriminator ranks the generator's samples but never moves them: the two are not adversaries.
        logits = self.score(features, hypotheses.detach())
        return {
            "pred_quaternions": hypotheses.quaternions,
            "pred_rotations": hypotheses.rotations,
            "pred_translations": hypotheses.translations,
            "pred_log_scales": hypotheses.log_scales,
            "pred_logits": logits,
            "features": features,
        }

    def forward(
        self, images: torch.Tensor, crop_params: torch.Tensor, mask: torch.Tensor | None = None, start_block: int = 0
    ) -> dict[str, torch.Tensor | None]:
        if mask is None:
            mask = torch.ones(images.shape[:2], dtype=torch.bool, device=images.device)
        return self.heads(self.encode(images, crop_params, mask, start_block))


def build_model(config: ModelConfig) -> ADen:
    return ADen(config)

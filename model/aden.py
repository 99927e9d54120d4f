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
from model.patch_fusion import PatchFusion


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
        if config.feature_norm:
            # Set from the training crops by `fit_feature_norm`; the identity until then.
            self.register_buffer("feature_mean", torch.zeros(config.feature_dim))
            self.register_buffer("feature_std", torch.ones(config.feature_dim))
        self.crop_encoding = HarmonicEmbedding(config.crop_frequencies)
        if config.pooling == "patches":
            self.fusion: nn.Module = PatchFusion(config, config.feature_dim, config.crop_encoding_dim)
        else:
            token_dim = config.feature_dim + config.crop_encoding_dim
            self.fusion = FusionTransformer(config, 2 * token_dim if config.reference_concat else token_dim)
        self.generator = PoseGenerator(config)
        self.discriminator = PoseDiscriminator(config)
        self.aux_generator = (
            PoseGenerator(config.replace(num_hypotheses=config.aux_hypotheses)) if config.aux_hypotheses else None
        )

    def encode(
        self,
        images: torch.Tensor,
        crop_params: torch.Tensor,
        mask: torch.Tensor,
        start_block: int = 0,
        matcher_maps: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Fused per-image features G (B, N, D).

        With start_block = k > 0, `images` are cached backbone stem maps (B, N, C, h, w), the output of
        `backbone.stem(crops, k)`, and only the rest of the backbone runs (frozen-stem training); a model with
        `matcher_features` then takes the crops' cached matcher maps (B, N, C', g, g) too.
        """
        batch, views = images.shape[:2]
        # Only real images go through the backbone: padding costs nothing and cannot leak.
        real = images[mask]
        if matcher_maps is not None:
            features = self.backbone(real, start_block, matcher_maps[mask])
        else:  # (V, F) or (V, T, F)
            features = self.backbone(real, start_block) if start_block else self.backbone(real)
        tokens = features.new_zeros(batch, views, *features.shape[1:])
        tokens[mask] = features
        return self.fuse(tokens, crop_params, mask)

    def fuse(self, image_features: torch.Tensor, crop_params: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Backbone features (B, N, F), or patches (B, N, T, F), of each image, with its crop, -> fused G (B, N, D).

        Each image's backbone feature depends on that image alone, so an evaluation that meets a frame in
        many sets computes it once and starts here.
        """
        if self.config.feature_norm:
            image_features = (image_features - self.feature_mean) / self.feature_std
        crops = self.crop_encoding(crop_params.to(image_features.dtype))
        if self.config.pooling == "patches":
            return self.fusion(image_features, crops, mask)
        tokens = torch.cat([image_features, crops], dim=-1)
        if self.config.reference_concat:
            tokens = torch.cat([tokens, tokens[:, :1].expand_as(tokens)], dim=-1)
        return self.fusion(tokens, mask)

    def score(self, features: torch.Tensor, hypotheses: Hypotheses) -> torch.Tensor:
        """Discriminator logits (B, N, K) for any K poses per image."""
        return self.discriminator(features, hypotheses.rotations, hypotheses.translations)

    def heads(self, features: torch.Tensor, hypotheses_grad: bool = True) -> dict[str, torch.Tensor | None]:
        """Fused features G (B, N, D) -> the prediction dict of `forward`.

        hypotheses_grad=False: the M hypotheses and their logits without autograd (the features keep theirs), for
        a loss that back-propagates through a few selected hypotheses only (ADenCriterion regenerates those).
        """
        with torch.set_grad_enabled(hypotheses_grad and torch.is_grad_enabled()):
            hypotheses = self.generator(features)
            # The discriminator ranks the generator's samples but never moves them: the two are not adversaries.
            logits = self.score(features, hypotheses.detach())
        extra = {}
        if self.aux_generator is not None and self.training:
            auxiliary = self.aux_generator(features)
            extra = {"aux_rotations": auxiliary.rotations, "aux_translations": auxiliary.translations}
        return {
            **extra,
            "pred_quaternions": hypotheses.quaternions,
            "pred_rotations": hypotheses.rotations,
            "pred_translations": hypotheses.translations,
            "pred_log_scales": hypotheses.log_scales,
            "pred_logits": logits,
            "features": features,
        }

    def forward(
        self,
        images: torch.Tensor,
        crop_params: torch.Tensor,
        mask: torch.Tensor | None = None,
        start_block: int = 0,
        hypotheses_grad: bool = True,
        matcher_maps: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor | None]:
        if mask is None:
            mask = torch.ones(images.shape[:2], dtype=torch.bool, device=images.device)
        return self.heads(self.encode(images, crop_params, mask, start_block, matcher_maps), hypotheses_grad)


@torch.no_grad()
def fit_feature_norm(model: ADen, features: torch.Tensor) -> None:
    """Sets the per-channel statistics of `ModelConfig.feature_norm` from backbone features (V, feature_dim), or
    patches (V, T, feature_dim): every patch is a sample of the same channels."""
    if not model.config.feature_norm:
        raise ValueError("this model has no feature normalisation (ModelConfig.feature_norm is False)")
    features = features.reshape(-1, features.shape[-1]).float()
    model.feature_mean.copy_(features.mean(0))
    model.feature_std.copy_(features.std(0) + 1e-3)  # the floor keeps dead channels (all zeros) finite


def build_model(config: ModelConfig) -> ADen:
    return ADen(config)

"""Pose discriminator: one logit per hypothesis, x_{i,m} = MLP(G_i + MLP(P_{i,m}))."""

from __future__ import annotations

import torch
from torch import nn

from model.config import ModelConfig
from model.encodings import HarmonicEmbedding, mlp
from model.geometry import pose_to_vector


class PoseDiscriminator(nn.Module):
    """Scores K poses per image against the fused features: G (B, N, D), poses (B, N, K) -> logits (B, N, K).

    The 12 pose numbers ([R row-major, t]) are harmonically embedded before the MLP; the scoring MLP
    follows RelPose++'s (LeakyReLU, 256 wide). Probabilities are a softmax over an image's hypotheses.
    """

    folded = True  # inference: two linear layers folded into one (_folded); False: the plain form

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.pose_encoding = HarmonicEmbedding(config.pose_frequencies, include_input=True)
        self.pose_mlp = mlp([self.pose_encoding.output_dim(12), config.d_model, config.d_model])
        self.feature_norm = nn.BatchNorm1d(config.d_model, affine=False) if config.discriminator_standardize else None
        hidden = config.head_hidden
        self.score_mlp = mlp([config.d_model, hidden, hidden, 1], activation=nn.LeakyReLU)

    def forward(self, features: torch.Tensor, rotations: torch.Tensor, translations: torch.Tensor) -> torch.Tensor:
        if self.feature_norm is not None:
            features = self.feature_norm(features.flatten(0, -2)).view_as(features)
        encoded = self.pose_encoding(pose_to_vector(rotations, translations))  # (B, N, K, 12 * 9)
        if self.folded and not torch.is_grad_enabled():
            return self._folded(features, encoded).squeeze(-1).float()
        poses = self.pose_mlp(encoded)  # (B, N, K, D)
        return self.score_mlp(features.unsqueeze(2) + poses).squeeze(-1).float()

    def _folded(self, features: torch.Tensor, encoded: torch.Tensor) -> torch.Tensor:
        """score_mlp(G_i + pose_mlp(x)) with the two linear layers that meet there (pose_mlp's last, no activation
        after it, and score_mlp's first) folded into one, and G_i's share computed once per image:
        W_s (G + W_p h + b_p) + b_s = W_s G + (W_s W_p) h + (W_s b_p + b_s). One K-row layer fewer (inference only).
        """
        last, first = self.pose_mlp[-1], self.score_mlp[0]
        weight = first.weight @ last.weight  # (H, D)
        bias = first.weight @ last.bias + first.bias  # (H,)
        hidden = self.pose_mlp[:-1](encoded)  # (B, N, K, D)
        per_image = nn.functional.linear(features, first.weight)  # (B, N, H)
        x = nn.functional.linear(hidden, weight, bias) + per_image.unsqueeze(2)
        return self.score_mlp[1:](x)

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

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.pose_encoding = HarmonicEmbedding(config.pose_frequencies, include_input=True)
        self.pose_mlp = mlp([self.pose_encoding.output_dim(12), config.d_model, config.d_model])
        hidden = config.head_hidden
        self.score_mlp = mlp([config.d_model, hidden, hidden, 1], activation=nn.LeakyReLU)

    def forward(self, features: torch.Tensor, rotations: torch.Tensor, translations: torch.Tensor) -> torch.Tensor:
        poses = self.pose_mlp(self.pose_encoding(pose_to_vector(rotations, translations)))  # (B, N, K, D)
        return self.score_mlp(features.unsqueeze(2) + poses).squeeze(-1).float()

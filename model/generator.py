"""Pose generator: M learnable queries -> M pose hypotheses per image, P_{i,m} = MLP(G_i + MLP(e_m))."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.config import ModelConfig
from model.encodings import mlp
from model.geometry import normalize_quaternion, quaternion_to_matrix


@dataclass
class Hypotheses:
    """M pose hypotheses per image, in the project's convention (see model/geometry.py)."""

    quaternions: torch.Tensor  # (B, N, M, 4) unit, xyzw
    rotations: torch.Tensor  # (B, N, M, 3, 3)
    translations: torch.Tensor  # (B, N, M, 3)
    log_scales: torch.Tensor | None = None  # (B, N, M) mixture-model kernel scales, when predicted

    def detach(self) -> Hypotheses:
        scales = None if self.log_scales is None else self.log_scales.detach()
        return Hypotheses(self.quaternions.detach(), self.rotations.detach(), self.translations.detach(), scales)


class PoseGenerator(nn.Module):
    """Fused features G (B, N, D) -> `Hypotheses` with M = config.num_hypotheses per image.

    Each query e_m is free to specialise in a region of pose space (as DETR's object queries do);
    only the hypotheses nearest the ground truth are trained, so the others can cover other modes.
    Each hypothesis is 7 numbers: a quaternion (normalised here) and a translation.
    """

    factored = True  # inference: the first layer split per image and per query (_pose_mlp_factored); False: plain

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.queries = nn.Embedding(config.num_hypotheses, config.query_dim)  # e_m ~ N(0, 1) at init
        # The LayerNorm puts MLP(e_m) on the scale of G_i (itself layer-normed): without it G dominates,
        # all M hypotheses start near one rotation, and the queries far from every ground truth never
        # get a gradient. Its gain starts at 2, which spreads the initial hypotheses over SO(3) about
        # as densely as uniform samples (measured: best-of-500 error 21 deg vs 18 deg uniform, 99 deg without).
        self.query_mlp = nn.Sequential(
            mlp([config.query_dim, config.d_model, config.d_model]), nn.LayerNorm(config.d_model)
        )
        nn.init.constant_(self.query_mlp[1].weight, 2.0)
        out_dim = 7 + (1 if config.predict_mixture_scale else 0)
        self.pose_mlp = mlp([config.d_model, config.head_hidden, config.head_hidden, out_dim])
        with torch.no_grad():
            # Start translations at the typical camera ([0, 0, 1] in the first camera's frame).
            self.pose_mlp[-1].bias[4:7] = torch.tensor([0.0, 0.0, 1.0])

    def forward(
        self, features: torch.Tensor, query_noise_std: float = 0.0, query_index: torch.Tensor | None = None
    ) -> Hypotheses:
        """G (B, N, D) -> hypotheses (B, N, M, ...). Noise N(0, std) on e_m makes the paper's negatives.

        query_index (B, N, k): only those queries' hypotheses (B, N, k, ...), the same numbers as the matching rows
        of the full output. Training uses it to back-propagate through the few hypotheses a loss selects, not all M.
        """
        batch, views, _ = features.shape
        if query_index is not None:
            queries = self.queries(query_index)  # (B, N, k, Q)
            if query_noise_std > 0:
                queries = queries + query_noise_std * torch.randn_like(queries)
            raw = self.pose_mlp(features.unsqueeze(2) + self.query_mlp(queries)).float()
            return self._hypotheses(raw)
        queries = self.queries.weight  # (M, Q)
        if query_noise_std > 0:
            noise = torch.randn(batch, views, *queries.shape, device=queries.device, dtype=queries.dtype)
            embedded = self.query_mlp(queries + query_noise_std * noise)  # (B, N, M, D)
        else:
            embedded = self.query_mlp(queries).expand(batch, views, -1, -1)  # (B, N, M, D)
        # float32 from here on, also under bf16 autocast: bf16's 8 bits of mantissa would round rotations
        # to about half a degree, the size of the errors the paper's Acc@5 measures.
        if query_noise_std > 0 or torch.is_grad_enabled() or not self.factored:
            raw = self.pose_mlp(features.unsqueeze(2) + embedded).float()  # (B, N, M, 7 or 8)
        else:
            raw = self._pose_mlp_factored(features, embedded[0, 0]).float()
        return self._hypotheses(raw)

    @staticmethod
    def _hypotheses(raw: torch.Tensor) -> Hypotheses:
        quaternions = normalize_quaternion(raw[..., :4])
        log_scales = raw[..., 7] if raw.shape[-1] == 8 else None
        return Hypotheses(quaternions, quaternion_to_matrix(quaternions), raw[..., 4:7], log_scales)

    def _pose_mlp_factored(self, features: torch.Tensor, embedded: torch.Tensor) -> torch.Tensor:
        """pose_mlp(G_i + e_m) with its first layer split, W(G_i + e_m) + b = W G_i + (W e_m + b): that layer then
        costs N + M rows instead of N x M. The same function (inference only; training keeps the plain form).

        features (B, N, D), embedded (M, D) -> (B, N, M, out).
        """
        first = self.pose_mlp[0]
        per_image = torch.nn.functional.linear(features, first.weight)  # (B, N, H)
        per_query = first(embedded)  # (M, H)
        return self.pose_mlp[1:](per_image.unsqueeze(2) + per_query)  # (B, N, M, out)

"""The uniform-grid baseline of RelPose / Implicit-PDF: score K fixed rotations instead of M generated ones.

The scorer is ADen's discriminator (trained with random rotations as negatives for this baseline).
Each image's K grid rotations are paired with one translation, the mean of its generated translations,
because a rotation grid carries no translation (RelPose predicts none; RelPose++ uses a separate head).
Scoring runs in chunks of the grid, keeping only the best `keep` per image, so 500k rotations need
memory for one chunk, not for the whole grid.
"""

from __future__ import annotations

import torch

from model.aden import ADen
from model.geometry import matrix_to_quaternion, super_fibonacci_rotations


class RotationGrid:
    """A super-Fibonacci grid of `size` rotations, built once and shared by every set scored with it."""

    def __init__(self, size: int, chunk: int = 4096) -> None:
        if size < 1:
            raise ValueError(f"grid size must be >= 1, got {size}")
        self.size, self.chunk = size, chunk
        self.rotations = super_fibonacci_rotations(size)  # (K, 3, 3)

    @torch.inference_mode()
    def heads(self, model: ADen, features: torch.Tensor, keep: int = 5) -> dict[str, torch.Tensor | None]:
        """Fused features G (B, N, D) -> the prediction dict of `ADen.heads`, holding the best `keep` rotations.

        `pred_logits` are the kept rotations' log-probabilities under a softmax over the whole grid.
        """
        batch, views, _ = features.shape
        translation = model.generator(features).translations.mean(dim=2, keepdim=True)  # (B, N, 1, 3)
        keep = min(keep, self.size)
        best_logits = features.new_full((batch, views, 0), float("-inf"))
        best_index = torch.zeros(batch, views, 0, dtype=torch.long, device=features.device)
        normaliser = features.new_full((batch, views), float("-inf"))
        grid = self.rotations.to(features.device)
        for start in range(0, self.size, self.chunk):
            rotations = grid[start : start + self.chunk].expand(batch, views, -1, 3, 3)
            translations = translation.expand(-1, -1, rotations.shape[2], -1)
            logits = model.discriminator(features, rotations, translations)  # (B, N, chunk)
            normaliser = torch.logaddexp(normaliser, torch.logsumexp(logits, dim=-1))
            index = torch.arange(start, start + logits.shape[-1], device=features.device).expand_as(logits)
            best_logits, chosen = torch.cat([best_logits, logits], -1).topk(keep, dim=-1)
            best_index = torch.cat([best_index, index], -1).gather(-1, chosen)
        rotations = grid[best_index]  # (B, N, keep, 3, 3)
        return {
            "pred_quaternions": matrix_to_quaternion(rotations),
            "pred_rotations": rotations,
            "pred_translations": translation.expand(-1, -1, keep, -1),
            "pred_log_scales": None,
            "pred_logits": best_logits - normaliser.unsqueeze(-1),
            "features": features,
        }

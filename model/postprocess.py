"""From network outputs to what a user reads: per image, hypotheses ranked by probability, and their modes.

Image 1 is the canonical frame by definition: its answer is the identity rotation and translation
[0, 0, 1] with probability 1 (one mode, all the mass), whatever the network said about it.
Probabilities are the softmax of the ranking's scores divided by a temperature: the discriminator's logits (the
paper's), or MM's log density of the generated set (the supplement's, scored at the discriminator's top candidates
as the service does). 1 is the raw softmax; a checkpoint calibrated by `aden calibrate` stores its own
(model/calibration.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch

from model.density import kde_log_density, mixture_log_density
from model.geometry import canonical_pose, matrix_to_quaternion, pairwise_quaternion_distance
from model.modes import Modes, image_modes, looks_symmetric, mass_within

Ranking = Literal["discriminator", "kde", "mm"]


@dataclass
class ImagePoses:
    """The ranked hypotheses of one image, best first (K = top_k, or 1 for the reference image)."""

    rotations: torch.Tensor  # (K, 3, 3)
    quaternions: torch.Tensor  # (K, 4) xyzw
    translations: torch.Tensor  # (K, 3)
    probabilities: torch.Tensor  # (K,) in [0, 1], descending
    # The image's modes over all M hypotheses (model/modes.py), most probable first.
    modes: Modes | None = None
    # The probability of the hypotheses within 15 degrees of the top-1, and whether the modes look symmetric.
    mass_within_15deg: float = 1.0
    symmetric: bool = False
    # With geometry (model/two_view): how many inlier matches of the pair (image 1, this image) the top
    # hypothesis explains (0 when the pair had too few to be trusted); None without geometry, and for image 1.
    geometry_inliers: int | None = None

    @property
    def best_rotation(self) -> torch.Tensor:
        return self.rotations[0]

    @property
    def best_translation(self) -> torch.Tensor:
        return self.translations[0]


def reference_poses(dtype: torch.dtype = torch.float32) -> ImagePoses:
    rotation, translation = canonical_pose(dtype)
    quaternion, one = matrix_to_quaternion(rotation)[None], torch.ones(1, dtype=dtype)
    mode = Modes(rotation[None], quaternion, translation[None], one, torch.zeros(1, dtype=dtype), torch.ones(1).long())
    return ImagePoses(rotation[None], quaternion, translation[None], one, modes=mode)


@torch.no_grad()
def hypothesis_log_scores(
    outputs: dict,
    ranking: Ranking = "discriminator",
    bandwidth: float = 0.13,
    temperature: float = 1.0,
    candidates: int | None = None,
) -> torch.Tensor:
    """Unnormalised log-probabilities (B, N, M) of each hypothesis under the chosen ranking.

    discriminator: its logits (the paper's). kde / mm: the log density of the generated set evaluated at each of its
    own samples (the supplement's inference ablation); MM's weights are the discriminator's raw softmax.
    temperature: divides the scores of any ranking (model/calibration.py fits it per ranking), so it changes the
    probabilities, never their order.
    candidates (mm only): the density is evaluated at the discriminator's top `candidates` hypotheses alone, still
    against all M components, and the others get probability 0: K x M distances an image instead of M x M.
    """
    if not (math.isfinite(temperature) and temperature > 0):
        raise ValueError(f"temperature must be a finite number > 0, got {temperature}")
    if candidates is not None and candidates < 1:
        raise ValueError(f"candidates must be >= 1, got {candidates}")
    return _raw_log_scores(outputs, ranking, bandwidth, candidates) / temperature


def _raw_log_scores(outputs: dict, ranking: Ranking, bandwidth: float, candidates: int | None) -> torch.Tensor:
    logits = outputs["pred_logits"]
    if ranking == "discriminator":
        return logits
    quaternions = outputs["pred_quaternions"]
    if ranking == "kde":
        return kde_log_density(pairwise_quaternion_distance(quaternions, quaternions), bandwidth)
    if ranking == "mm":
        scales = outputs.get("pred_log_scales")
        log_scales = scales if scales is not None else math.log(bandwidth)
        log_weights = torch.log_softmax(logits, dim=-1)
        if candidates is None or candidates >= logits.shape[-1]:
            return mixture_log_density(pairwise_quaternion_distance(quaternions, quaternions), log_weights, log_scales)
        index = logits.topk(candidates, dim=-1).indices  # (B, N, K)
        queries = quaternions.take_along_dim(index[..., None], dim=2)
        density = mixture_log_density(pairwise_quaternion_distance(queries, quaternions), log_weights, log_scales)
        return torch.full_like(logits, -math.inf).scatter(-1, index, density)
    raise ValueError(f"unknown ranking {ranking!r}; use discriminator, kde or mm")


@torch.no_grad()
def rank_hypotheses(
    outputs: dict,
    mask: torch.Tensor | None = None,
    top_k: int = 5,
    ranking: Ranking = "discriminator",
    bandwidth: float = 0.13,
    temperature: float = 1.0,
    candidates: int | None = None,
) -> list[list[ImagePoses]]:
    """Per set, per real image: the top_k hypotheses by probability (softmax over all M), and the modes of all M."""
    if top_k < 1:
        raise ValueError(f"top_k must be >= 1, got {top_k}")
    scores = hypothesis_log_scores(outputs, ranking, bandwidth, temperature, candidates)
    probabilities = torch.softmax(scores.float(), dim=-1)
    k = min(top_k, probabilities.shape[-1])
    top_probabilities, index = probabilities.topk(k, dim=-1)  # (B, N, k), descending
    rotations = outputs["pred_rotations"].float()
    translations = outputs["pred_translations"].float()
    quaternions = outputs["pred_quaternions"].float()
    # Every image's top k in one gather each: an image's answer is then a view, not three index ops of its own.
    top_rotations = rotations.take_along_dim(index[..., None, None], dim=2)
    top_quaternions = quaternions.take_along_dim(index[..., None], dim=2)
    top_translations = translations.take_along_dim(index[..., None], dim=2)
    if mask is None:
        mask = torch.ones(probabilities.shape[:2], dtype=torch.bool)
    # Every non-reference image of every set at once: modes and masses are computed in one vectorised pass.
    counts = [int(n) for n in mask.sum(-1)]
    where = [(b, i) for b, n in enumerate(counts) for i in range(1, n)]
    sets = torch.tensor([b for b, _ in where], dtype=torch.long)
    views = torch.tensor([i for _, i in where], dtype=torch.long)
    picked = quaternions[sets, views], rotations[sets, views], translations[sets, views], probabilities[sets, views]
    modes = iter(image_modes(*picked))
    masses = iter(mass_within(picked[0], picked[3]).tolist())
    results = []
    for b, n in enumerate(counts):
        images = [reference_poses()]
        for i in range(1, n):
            found = next(modes)
            images.append(
                ImagePoses(
                    top_rotations[b, i],
                    top_quaternions[b, i],
                    top_translations[b, i],
                    top_probabilities[b, i],
                    modes=found,
                    mass_within_15deg=next(masses),
                    symmetric=looks_symmetric(found),
                )
            )
        results.append(images)
    return results

"""From network outputs to what a user reads: per image, hypotheses ranked, with probabilities, and their modes.

Image 1 is the canonical frame by definition: its answer is the identity rotation and translation
[0, 0, 1] with probability 1 (one mode, all the mass), whatever the network said about it.
The ranking orders the hypotheses: the discriminator (the paper's), or a density of the generated set (the
supplement's KDE / MM; MM scored at the discriminator's top candidates, as the service does). Each hypothesis
carries two probabilities:
- `probabilities`, the ranking's own score normalised over what it scored: the discriminator's tempered softmax over
  the M, or the density's share over its candidates (ranking_probabilities). The list descends by it, so its first
  is the answer and a client's top-k or threshold by it keeps the ranking's answers.
- `discriminator_probabilities`, the discriminator's softmax divided by its temperature (1: the raw softmax; a
  checkpoint calibrated by `aden calibrate` stores its own, model/calibration.py): the belief the modes and
  mass_within_15deg sum. Under MM the best answer is the centre of the densest region of that belief rather than
  its single highest logit, and mass_within_15deg is the belief backing that answer.
Under the discriminator's ranking the two are the same numbers.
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
    probabilities: torch.Tensor  # (K,) in [0, 1]: the ranking's own, descending (the module's docstring)
    discriminator_probabilities: torch.Tensor  # (K,) the discriminator's tempered softmax of the same hypotheses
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
    return ImagePoses(rotation[None], quaternion, translation[None], one, one, modes=mode)


@torch.no_grad()
def hypothesis_log_scores(
    outputs: dict, ranking: Ranking = "discriminator", bandwidth: float = 0.13, candidates: int | None = None
) -> torch.Tensor:
    """The scores (B, N, M) each hypothesis is ranked by (a temperature would not change their order).

    discriminator: its logits (the paper's). kde / mm: the log density of the generated set evaluated at each of its
    own samples (the supplement's inference ablation); MM's weights are the discriminator's raw softmax.
    candidates (mm only): the density is evaluated at the discriminator's top `candidates` hypotheses alone, still
    against all M components, and the others are unscored (-inf): K x M distances an image instead of M x M.
    """
    if candidates is not None and candidates < 1:
        raise ValueError(f"candidates must be >= 1, got {candidates}")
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


def density_shares(scores: torch.Tensor) -> torch.Tensor:
    """(B, N, M) a density ranking's log scores -> each hypothesis's share of the density over the hypotheses it
    scored (the unscored, -inf, get 0): the probabilities a KDE / MM ranking's list carries.

    A share, not the density itself: the kernels are normalised as the paper writes them, only up to a constant on
    SO(3), so the density's ratios between hypotheses are what it says; over the scored candidates they make a
    distribution (summing to 1) that orders the hypotheses exactly as the scores do, so the answer stays the
    ranking's. The mass of each candidate's 15-degree neighbourhood would order them otherwise, and the candidates
    crowd one region, so those masses overlap and sum past 1."""
    return torch.softmax(scores, dim=-1)


def ranking_order(scores: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
    """(B, N, M) rank -> hypothesis: the scored hypotheses by score, then the unscored (-inf) ones by logit."""
    by_logit = logits.argsort(dim=-1, descending=True, stable=True)
    ranked = scores.take_along_dim(by_logit, dim=-1)  # in logit order, so that ties below keep it
    return by_logit.take_along_dim(ranked.argsort(dim=-1, descending=True, stable=True), dim=-1)


@torch.no_grad()
def rank_hypotheses(
    outputs: dict,
    mask: torch.Tensor | None = None,
    top_k: int = 5,
    ranking: Ranking = "discriminator",
    bandwidth: float = 0.13,
    temperature: float | torch.Tensor = 1.0,
    candidates: int | None = None,
) -> list[list[ImagePoses]]:
    """Per set, per real image: the ranking's top_k hypotheses with their probabilities (the ranking's own,
    descending) and the discriminator's, and the modes of all M (module docstring). `temperature`: one, or one a
    set (B,)."""
    if top_k < 1:
        raise ValueError(f"top_k must be >= 1, got {top_k}")
    temperatures = torch.as_tensor(temperature, dtype=torch.float32).reshape(-1)
    if not bool((torch.isfinite(temperatures) & (temperatures > 0)).all()):
        raise ValueError(f"temperature must be a finite number > 0, got {temperature}")
    if len(temperatures) not in (1, outputs["pred_logits"].shape[0]):
        raise ValueError(f"{len(temperatures)} temperatures for {outputs['pred_logits'].shape[0]} sets")
    probabilities = torch.softmax(outputs["pred_logits"].float() / temperatures[:, None, None], dim=-1)
    k = min(top_k, probabilities.shape[-1])
    order = None  # rank -> hypothesis; None: by probability
    if ranking == "discriminator":
        top_probabilities, index = probabilities.topk(k, dim=-1)  # (B, N, k), descending
        top_discriminator = top_probabilities
    else:
        scores = hypothesis_log_scores(outputs, ranking, bandwidth, candidates=candidates)
        order = ranking_order(scores, outputs["pred_logits"])
        index = order[..., :k]
        # The shares descend in the ranking's order: the scored by score, then the unscored at 0.
        top_probabilities = density_shares(scores.float()).take_along_dim(index, dim=-1)
        top_discriminator = probabilities.take_along_dim(index, dim=-1)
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
    picked_order = None if order is None else order[sets, views]
    modes = iter(image_modes(*picked, order=picked_order))
    best = None if picked_order is None else picked_order[:, 0]
    masses = iter(mass_within(picked[0], picked[3], best=best).tolist())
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
                    top_discriminator[b, i],
                    modes=found,
                    mass_within_15deg=next(masses),
                    symmetric=looks_symmetric(found),
                )
            )
        results.append(images)
    return results

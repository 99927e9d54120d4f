"""Pose modes: each image's M hypotheses grouped into modes, and the ambiguity figures built on them.

Greedy grouping, as non-maximum suppression does it: the most probable hypothesis not yet assigned becomes a
mode's representative and takes every unassigned hypothesis within `merge_deg` (geodesic) of it; repeat. All M
hypotheses count, each with its full softmax probability, not only the top-k returned. Membership depends only on
the order of the probabilities, so a temperature changes a mode's mass, never its members.

Per image:
- modes, sorted by probability: representative pose, summed probability, spread (the probability-weighted mean
  angle of the members to the representative, degrees) and size (members); at most `max_modes`, those with at
  least `min_probability` (the top mode always);
- mass_within_15deg: the probability of the hypotheses within 15 degrees of the top-1 (how much of the model's
  belief backs its best answer);
- symmetric: another mode holds at least half the top mode's mass and at least 0.1, with its representative at
  least 45 degrees from the top's (a far second answer of comparable weight, as a symmetric object gives; the
  separation keeps one broad blob cut into neighbouring modes from counting).
Per set: confidence, the smallest mass_within_15deg over images 2..N (the least certain image bounds the set).

Everything is vectorised over the images and the hypotheses: greedy_assignment solves the greedy rule as a fixed
point over all hypotheses at once, in a dozen steps, rather than one mode at a time (a calibrated, flat softmax has
a hundred modes), from one (M, M) neighbour matrix per image.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

MERGE_DEG = 15.0
NEAR_DEG = 15.0  # the radius of mass_within_15deg
MAX_MODES = 8
MIN_MODE_PROBABILITY = 0.01
CHUNK_IMAGES = 16
SYMMETRY_RATIO = 0.5
SYMMETRY_MIN_PROBABILITY = 0.1
SYMMETRY_MIN_SEPARATION_DEG = 45.0


@dataclass
class Modes:
    """One image's modes, most probable first (K modes)."""

    rotations: torch.Tensor  # (K, 3, 3) the representatives' world-to-camera rotations
    quaternions: torch.Tensor  # (K, 4) xyzw
    translations: torch.Tensor  # (K, 3)
    probabilities: torch.Tensor  # (K,) summed over the members; sums to <= 1
    spreads_deg: torch.Tensor  # (K,) probability-weighted mean angle of the members to the representative
    sizes: torch.Tensor  # (K,) int64 member counts

    def __len__(self) -> int:
        return len(self.probabilities)


def _within(quaternions: torch.Tensor, centre: torch.Tensor, degrees: float) -> torch.Tensor:
    """(I, M) bool: hypotheses within `degrees` of each image's centre (I, 4). |<q, c>| >= cos(angle / 2), no acos."""
    dots = (quaternions * centre[:, None, :]).sum(-1).abs()
    return dots >= math.cos(math.radians(degrees) / 2)


def rotation_angle_deg(qa: torch.Tensor, qb: torch.Tensor) -> torch.Tensor:
    """Geodesic angles (degrees) between rotations given as unit quaternions (..., 4), of either sign.

    4 asin(|qa - s qb| / 2), s the sign of <qa, qb>: exact near 0, where 2 acos |<qa, qb>| loses a twentieth of a
    degree to float32 rounding."""
    sign = torch.where((qa * qb).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    chord = (qa - sign * qb).norm(dim=-1).clamp(max=2.0)
    return torch.rad2deg(4 * torch.asin(chord / 2))


def greedy_assignment(
    quaternions: torch.Tensor, probabilities: torch.Tensor, merge_deg: float = MERGE_DEG
) -> tuple[torch.Tensor, torch.Tensor]:
    """(I, M, 4) unit quaternions, (I, M) probabilities -> (assignment (I, M), representatives (I, K)).

    assignment[i, j]: the greedy mode of hypothesis j (0 = the first found, that of the most probable hypothesis);
    representatives[i, k]: the hypothesis index of mode k, -1 where image i has fewer modes. Every hypothesis is
    grouped, exactly as the one-mode-at-a-time loop would, but without its loop over modes (a flat, calibrated
    softmax gives a hundred of them): in probability order, a hypothesis represents a mode iff no earlier
    representative lies within merge_deg of it. That rule is solved as a fixed point over all hypotheses at once
    (Cluster-NMS, Zheng et al. 2021): start with every hypothesis a representative, drop those with an earlier
    representative near them, repeat until nothing changes; each step settles at least the next hypothesis in order,
    and in practice a dozen steps settle all 500. Each hypothesis then joins the earliest representative near it.
    """
    count, m = probabilities.shape
    order = probabilities.argsort(dim=-1, descending=True, stable=True)  # rank -> hypothesis
    ranked = quaternions.gather(1, order[..., None].expand(-1, -1, 4))
    near = (ranked @ ranked.transpose(-1, -2)).abs_() >= math.cos(math.radians(merge_deg) / 2)  # (I, M, M), by rank
    near.diagonal(dim1=-2, dim2=-1).fill_(True)  # itself, whatever rounding says
    # Each rank's neighbours as a list of ranks, ascending, padded with the sentinel m (never a representative).
    image, row, column = near.nonzero(as_tuple=True)  # sorted by (image, row, column)
    flat = image * m + row
    counts = torch.bincount(flat, minlength=count * m)
    starts = (counts.cumsum(0) - counts)[flat]
    lists = torch.full((count, m, int(counts.max())), m, dtype=torch.long)
    lists[image, row, torch.arange(len(row)) - starts] = column
    earlier = lists < torch.arange(m)[None, :, None]
    keep = torch.ones(count, m + 1, dtype=torch.bool)
    keep[:, m] = False

    def flags() -> torch.Tensor:  # (I, M, width): which neighbours are representatives
        return keep.gather(1, lists.flatten(1)).view(lists.shape)

    while True:
        settled = ~(flags() & earlier).any(-1)
        if torch.equal(settled, keep[:, :m]):
            break
        keep[:, :m] = settled
    representative = lists.gather(2, flags().to(torch.uint8).argmax(-1, keepdim=True))[..., 0]  # earliest near
    mode_of_rank = keep[:, :m].cumsum(-1) - 1  # a representative's mode: its place among them, by rank
    assignment = torch.empty(count, m, dtype=torch.long).scatter_(1, order, mode_of_rank.gather(1, representative))
    kept_image, kept_rank = keep[:, :m].nonzero(as_tuple=True)
    representatives = torch.full((count, int(keep.sum(-1).max())), -1, dtype=torch.long)
    representatives[kept_image, mode_of_rank[kept_image, kept_rank]] = order[kept_image, kept_rank]
    return assignment, representatives


def mass_within(quaternions: torch.Tensor, probabilities: torch.Tensor, degrees: float = NEAR_DEG) -> torch.Tensor:
    """(I,) the probability of the hypotheses within `degrees` of each image's most probable one."""
    rows = torch.arange(len(probabilities))
    top = quaternions[rows, probabilities.argmax(-1)]
    return (probabilities * _within(quaternions, top, degrees)).sum(-1)


def image_modes(
    quaternions: torch.Tensor,
    rotations: torch.Tensor,
    translations: torch.Tensor,
    probabilities: torch.Tensor,
    merge_deg: float = MERGE_DEG,
    max_modes: int = MAX_MODES,
    min_probability: float = MIN_MODE_PROBABILITY,
) -> list[Modes]:
    """Per image (I of them, M hypotheses each: (I, M, 4), (I, M, 3, 3), (I, M, 3), (I, M)), its modes."""
    count = len(probabilities)
    if count > CHUNK_IMAGES:  # bounds the (I, M, M) neighbour matrix of one call (an evaluation batch: 112 images)
        results = []
        for start in range(0, count, CHUNK_IMAGES):
            part = slice(start, start + CHUNK_IMAGES)
            inputs = quaternions[part], rotations[part], translations[part], probabilities[part]
            results += image_modes(*inputs, merge_deg, max_modes, min_probability)
        return results
    if count == 0:
        return []
    slot, reps = greedy_assignment(quaternions, probabilities, merge_deg)
    slots = reps.shape[1]
    mass = torch.zeros(count, slots).scatter_add_(1, slot, probabilities)
    sizes = torch.zeros(count, slots, dtype=torch.long).scatter_add_(1, slot, torch.ones_like(slot))
    rows = torch.arange(count)[:, None]
    rep_of_member = quaternions[rows, reps.clamp(min=0).gather(1, slot)]  # (I, M, 4)
    angles = rotation_angle_deg(quaternions, rep_of_member)
    spread = torch.zeros(count, slots).scatter_add_(1, slot, probabilities * angles)
    spread = torch.where(mass > 0, spread / mass.clamp(min=torch.finfo(mass.dtype).tiny), torch.zeros_like(spread))
    order = mass.masked_fill(reps < 0, -1.0).argsort(dim=-1, descending=True, stable=True)
    results = []
    for i in range(count):
        ranked = order[i][:max_modes]
        keep = ranked[(mass[i, ranked] >= min_probability) & (reps[i, ranked] >= 0)]
        if len(keep) == 0:  # the top mode always, even below the floor
            keep = ranked[:1]
        index = reps[i, keep]
        results.append(
            Modes(
                rotations[i, index],
                quaternions[i, index],
                translations[i, index],
                mass[i, keep],
                spread[i, keep],
                sizes[i, keep],
            )
        )
    return results


def looks_symmetric(modes: Modes) -> bool:
    """The module's rule: a second answer of comparable mass, far from the first."""
    if len(modes) < 2:
        return False
    top = modes.probabilities[0]
    comparable = (modes.probabilities[1:] >= SYMMETRY_RATIO * top) & (
        modes.probabilities[1:] >= SYMMETRY_MIN_PROBABILITY
    )
    far = rotation_angle_deg(modes.quaternions[1:], modes.quaternions[:1]) >= SYMMETRY_MIN_SEPARATION_DEG
    return bool((comparable & far).any())


def set_confidence(masses: Sequence[float]) -> float:
    """A set's confidence from its images' mass_within_15deg, image 1 first: the smallest over images 2..N."""
    others = list(masses[1:])
    return float(min(others)) if others else 1.0

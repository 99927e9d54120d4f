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

The neighbours come from one (M, M) matrix per image; the greedy rule itself is one pass over the ranks on
bitsets (a calibrated, flat softmax has hundreds of modes, too many for a tensor op per mode).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

MERGE_DEG = 15.0
NEAR_DEG = 15.0  # the radius of mass_within_15deg
MAX_MODES = 8
MIN_MODE_PROBABILITY = 0.01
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
    quaternions: torch.Tensor,
    probabilities: torch.Tensor,
    merge_deg: float = MERGE_DEG,
    order: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(I, M, 4) unit quaternions, (I, M) probabilities -> (assignment (I, M), representatives (I, K)).

    `order` (I, M), rank -> hypothesis, replaces the probability order (a density ranking orders the hypotheses by
    its own scores while the probabilities stay the discriminator's).

    assignment[i, j]: the greedy mode of hypothesis j (0 = the first found, that of the most probable hypothesis);
    representatives[i, k]: the hypothesis index of mode k, -1 where image i has fewer modes. Every hypothesis is
    grouped, exactly as the one-mode-at-a-time loop would: in probability order, a hypothesis represents a mode iff
    no earlier representative lies within merge_deg of it, and each hypothesis joins the earliest representative
    near it. A calibrated, flat softmax has a hundred modes and more, so the representatives are found on
    bitsets (_greedy_pass), where a tensor op per mode would cost more per call than the whole pass.
    """
    count, m = probabilities.shape
    if order is None:
        order = probabilities.argsort(dim=-1, descending=True, stable=True)  # rank -> hypothesis
    ranked = quaternions.gather(1, order[..., None].expand(-1, -1, 4)).float()
    # |<q, q'>| >= cos(angle / 2), no acos, every image in one product. The product is torch's, not numpy's: numpy's
    # BLAS keeps a thread pool of its own, which fights the model's OpenMP team for the cores. The threshold is
    # numpy's: its elementwise comparison ran about 3x faster than torch's here (and uses no BLAS).
    dots = torch.bmm(ranked, ranked.transpose(1, 2)).numpy()
    near_np = np.abs(dots, out=dots) >= math.cos(math.radians(merge_deg) / 2)
    near_np[:, np.arange(m), np.arange(m)] = True  # itself, whatever rounding says
    mode_of_rank = np.empty((count, m), dtype=np.int64)
    kept_ranks = []
    for i in range(count):
        mode_of_rank[i], kept = _greedy_pass(near_np[i])
        kept_ranks.append(kept)
    assignment = torch.empty(count, m, dtype=torch.long).scatter_(1, order, torch.from_numpy(mode_of_rank))
    representatives = torch.full((count, max(len(k) for k in kept_ranks)), -1, dtype=torch.long)
    for i, kept in enumerate(kept_ranks):
        representatives[i, : len(kept)] = order[i, kept]
    return assignment, representatives


def _greedy_pass(near: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """(M, M) bool neighbours by rank -> (each rank's mode (M,), the representatives' ranks ascending).

    `covered`, a Python int bitset, holds every rank near a representative so far: the next representative is
    its lowest clear bit (every rank above a representative was covered before it was chosen), so the loop runs
    once a mode, not once a hypothesis. Each rank then joins the earliest representative near it: the first True
    down its column of the representatives' rows."""
    m = len(near)
    width = (m + 7) // 8
    packed = np.packbits(near, axis=1, bitorder="little").tobytes()
    everything = (1 << m) - 1
    covered, rank, kept = 0, 0, []
    while True:
        kept.append(rank)
        covered |= int.from_bytes(packed[rank * width : (rank + 1) * width], "little")
        free = everything & ~covered
        if not free:
            break
        rank = (free & -free).bit_length() - 1
    return near[kept].argmax(axis=0), kept


def mass_within(
    quaternions: torch.Tensor,
    probabilities: torch.Tensor,
    degrees: float = NEAR_DEG,
    best: torch.Tensor | None = None,
) -> torch.Tensor:
    """(I,) the probability of the hypotheses within `degrees` of each image's best one: its most probable, or the
    index `best` (I,) a density ranking chose."""
    rows = torch.arange(len(probabilities))
    top = quaternions[rows, probabilities.argmax(-1) if best is None else best]
    return (probabilities * _within(quaternions, top, degrees)).sum(-1)


def image_modes(
    quaternions: torch.Tensor,
    rotations: torch.Tensor,
    translations: torch.Tensor,
    probabilities: torch.Tensor,
    merge_deg: float = MERGE_DEG,
    max_modes: int = MAX_MODES,
    min_probability: float = MIN_MODE_PROBABILITY,
    order: torch.Tensor | None = None,
) -> list[Modes]:
    """Per image (I of them, M hypotheses each: (I, M, 4), (I, M, 3, 3), (I, M, 3), (I, M)), its modes; `order`: see
    greedy_assignment."""
    count = len(probabilities)
    if count == 0:
        return []
    slot, reps = greedy_assignment(quaternions, probabilities, merge_deg, order)
    slots = reps.shape[1]
    mass = torch.zeros(count, slots).scatter_add_(1, slot, probabilities)
    sizes = torch.zeros(count, slots, dtype=torch.long).scatter_add_(1, slot, torch.ones_like(slot))
    rows = torch.arange(count)[:, None]
    rep_of_member = quaternions[rows, reps.clamp(min=0).gather(1, slot)]  # (I, M, 4)
    angles = rotation_angle_deg(quaternions, rep_of_member)
    spread = torch.zeros(count, slots).scatter_add_(1, slot, probabilities * angles)
    spread = torch.where(mass > 0, spread / mass.clamp(min=torch.finfo(mass.dtype).tiny), torch.zeros_like(spread))
    # The kept modes of every image at once: the max_modes heaviest, those of them at least min_probability (the
    # top mode always). Sorted by mass with the empty slots at -1, so the kept ones are a prefix of each row.
    by_mass = mass.masked_fill(reps < 0, -1.0)
    order = by_mass.argsort(dim=-1, descending=True, stable=True)[:, :max_modes]
    kept = (by_mass.gather(1, order) >= min_probability).sum(-1).clamp(min=1).tolist()
    index = reps.gather(1, order).clamp(min=0)
    fields = (
        rotations[rows, index],
        quaternions[rows, index],
        translations[rows, index],
        mass.gather(1, order),
        spread.gather(1, order),
        sizes.gather(1, order),
    )
    return [Modes(*(field[i, :n] for field in fields)) for i, n in enumerate(kept)]


def looks_symmetric(modes: Modes) -> bool:
    """The module's rule: a second answer of comparable mass, far from the first."""
    masses = modes.probabilities.tolist()  # at most max_modes floats: plain Python, no tensor op per test
    top = masses[0] if masses else 0.0
    comparable = [
        k for k, mass in enumerate(masses[1:], 1) if mass >= SYMMETRY_RATIO * top and mass >= SYMMETRY_MIN_PROBABILITY
    ]
    if not comparable:
        return False
    others = modes.quaternions[comparable]
    return bool((rotation_angle_deg(others, modes.quaternions[:1]) >= SYMMETRY_MIN_SEPARATION_DEG).any())


def set_confidence(masses: Sequence[float]) -> float:
    """A set's confidence from its images' mass_within_15deg, image 1 first: the smallest over images 2..N."""
    others = list(masses[1:])
    return float(min(others)) if others else 1.0

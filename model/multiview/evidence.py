"""What the matches of a whole set say about each of its photos: the rotation averaged over every trusted pair, and
the pairs that back it, each able to score any hypothesis for the photo.

A unary request with geometry on matches every pair of its photos (45 for 10), averages the rotations over the
trusted ones (model/multiview/averaging.py) and hands the ranking (model/two_view/guidance.py) one FrameEvidence a
photo: the averaged rotation joins ADen's hypotheses as their proposal, and each hypothesis R for photo i is scored
against every pair (i, j) that agrees with the solution, through the relative rotation it implies with photo j's
averaged rotation (R R_j^T, or R_j R^T, as the pair is stored). Photo 1 is the reference and gets none; a photo the
matches do not connect to photo 1 gets none either, and ADen's ranking of it stands.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from model.multiview.averaging import INLIER_RESIDUAL_DEG, PairRotation, average_rotations
from model.two_view.epipolar import PairGeometry

MAX_SCORING_PAIRS = 4  # a photo's pairs that score its hypotheses, the most inliers first (each costs ~6 ms)


@dataclass(frozen=True)
class PairEvidence:
    """A trusted pair (a, b) (X_b = R X_a) of the photo, and the other photo's averaged rotation."""

    pair: PairGeometry
    other_rotation: np.ndarray
    photo_is_second: bool  # the photo is b (else a)

    def relative(self, rotations: np.ndarray) -> np.ndarray:
        """(H, 3, 3) hypotheses R_i for the photo -> the pair's relative rotations R_ab they imply."""
        if self.photo_is_second:  # R_ab = R_i R_a^T
            return rotations @ self.other_rotation.T
        return self.other_rotation @ np.swapaxes(rotations, -1, -2)  # R_ab = R_b R_i^T


@dataclass(frozen=True)
class FrameEvidence:
    """One photo's evidence: its averaged rotation (the proposal) and the pairs that score its hypotheses."""

    rotation: np.ndarray
    pairs: tuple[PairEvidence, ...]
    # The one-pair path's pair (photo 1, photo i): its translation direction and the refinement use it.
    reference_pair: PairGeometry | None = None


def reference_evidence(pair: PairGeometry | None) -> FrameEvidence | None:
    """The evidence of one pair (photo 1, photo i): its rotation, scored against that pair alone (the path of
    geometry before the averaging; a session's pair with its first frame)."""
    if pair is None or not pair.trusted:
        return None
    return FrameEvidence(np.asarray(pair.rotation), (PairEvidence(pair, np.eye(3), True),), reference_pair=pair)


def set_evidence(
    count: int,
    pairs: dict[tuple[int, int], PairGeometry],
    max_scoring_pairs: int = MAX_SCORING_PAIRS,
) -> list[FrameEvidence | None]:
    """Per photo of a set of `count` (photo 0 the reference), its evidence from the matched `pairs` {(i, j): pair},
    i < j; None for photo 0 and for the photos the trusted pairs do not connect to it."""
    trusted = [(key, pair) for key, pair in sorted(pairs.items()) if pair.trusted]
    rotations = [PairRotation(i, j, np.asarray(p.rotation), float(p.inliers)) for (i, j), p in trusted]
    averaged = average_rotations(count, rotations)
    evidence: list[FrameEvidence | None] = [None]
    for photo in range(1, count):
        if not averaged.reached[photo]:
            evidence.append(None)
            continue
        backing = [
            (pair, (j if i == photo else i), i != photo)
            for ((i, j), pair), residual in zip(trusted, averaged.residual_deg, strict=True)
            if photo in (i, j) and residual <= INLIER_RESIDUAL_DEG
        ]
        backing.sort(key=lambda b: -b[0].inliers)
        scored = tuple(
            PairEvidence(pair, averaged.rotations[other], second) for pair, other, second in backing[:max_scoring_pairs]
        )
        evidence.append(FrameEvidence(averaged.rotations[photo], scored) if scored else None)
    return evidence


def all_pairs(count: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(count) for j in range(i + 1, count)]


def match_all(features: Sequence, fit: Callable[[object, object], PairGeometry]) -> dict[tuple[int, int], PairGeometry]:
    """Every pair of a set's photos fitted by `fit` (features a, features b) -> PairGeometry."""
    return {(i, j): fit(features[i], features[j]) for i, j in all_pairs(len(features))}

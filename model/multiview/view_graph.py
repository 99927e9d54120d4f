"""The frames of a set or a capture, the pairs matched between them, and the rotations averaged over those pairs.

A unary request matches every pair of its photos (45 for 10); a capture session matches each new frame with a
few of the frames before it (model/multiview/pair_selection.py). Either way the graph keeps each pair's
PairGeometry (its inliers and relative pose) and re-averages the rotations after each change, warm-started from
the last solution.

A pair joins the averaging when at least MIN_INLIERS matches support its relative pose. The homography rule of
the unary two-view path (model/two_view/epipolar.py's MAX_HOMOGRAPHY_RATIO) is not applied here: on dense
walk-arounds it refused the right relative pose of every close pair of a planar object (a book, a table top;
docs/capture.md), and the averaging's robust weights and loop checks are what reject a wrong pair among many.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.multiview.averaging import INLIER_RESIDUAL_DEG, PairRotation, average_rotations
from model.multiview.so3 import angle_deg
from model.multiview.support import FrameSupport
from model.two_view.epipolar import MIN_INLIERS, PairGeometry
from model.two_view.features import ImageFeatures
from model.two_view.relative_pose import poselib_pair

NO_HOMOGRAPHY_RULE = float("inf")


@dataclass
class ViewGraph:
    """Frames' features, matched pairs (i < j) and the averaged rotations (R_i: the first frame's camera
    coordinates to frame i's; the identity where frame i is not reached from frame 0)."""

    min_inliers: int = MIN_INLIERS
    frames: list[ImageFeatures] = field(default_factory=list)
    pairs: dict[tuple[int, int], PairGeometry] = field(default_factory=dict)
    rotations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    reached: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    support: list[FrameSupport] = field(default_factory=list)

    def add_frame(self, features: ImageFeatures) -> int:
        """Adds a frame (not yet matched); returns its index."""
        self.frames.append(features)
        return len(self.frames) - 1

    def match(self, i: int, j: int, min_inliers: int | None = None) -> PairGeometry:
        """Fits and keeps the pair (i, j), i < j; trusted with at least `min_inliers` (default: the graph's)."""
        if not 0 <= i < j < len(self.frames):
            raise ValueError(f"pair ({i}, {j}) is not two frames of {len(self.frames)} in order")
        needed = self.min_inliers if min_inliers is None else min_inliers
        pair = poselib_pair(self.frames[i], self.frames[j], min_inliers=needed, max_homography_ratio=NO_HOMOGRAPHY_RULE)
        self.pairs[(i, j)] = pair
        return pair

    def trusted_pairs(self) -> list[PairRotation]:
        return [
            PairRotation(i, j, pair.rotation, float(pair.inliers))
            for (i, j), pair in self.pairs.items()
            if pair.trusted
        ]

    def solve(self) -> np.ndarray:
        """Re-averages the rotations over the trusted pairs, from the last solution; returns the frames whose
        rotation moved by more than 1 degree (new frames included), as a bool (F,) array."""
        count = len(self.frames)
        previous = np.full((count, 3, 3), np.nan)
        previous[: len(self.rotations)] = np.where(self.reached[:, None, None], self.rotations, np.nan)
        trusted = self.trusted_pairs()
        averaged = average_rotations(count, trusted, initial=previous)
        moved = ~np.isfinite(previous).all(axis=(1, 2)) | np.zeros(count, dtype=bool)
        known = ~moved
        moved[known] = angle_deg(averaged.rotations[known], previous[known]) > 1.0
        moved |= np.r_[self.reached, np.zeros(count - len(self.reached), dtype=bool)] != averaged.reached
        self.rotations, self.reached = averaged.rotations, averaged.reached
        self.support = _support(count, trusted, averaged.residual_deg)
        return moved

    def pairs_of(self, frame: int) -> list[tuple[int, PairGeometry]]:
        """The trusted pairs frame `frame` is in, as (other frame, PairGeometry) with the pair oriented as stored
        (i < j)."""
        return [
            (j if i == frame else i, pair) for (i, j), pair in self.pairs.items() if pair.trusted and frame in (i, j)
        ]


def _support(frames: int, pairs: list[PairRotation], residual_deg: np.ndarray) -> list[FrameSupport]:
    counts, inliers = np.zeros(frames, dtype=np.int64), np.zeros(frames, dtype=np.int64)
    for pair, residual in zip(pairs, residual_deg, strict=True):
        if residual <= INLIER_RESIDUAL_DEG:
            for f in (pair.i, pair.j):
                counts[f] += 1
                inliers[f] += int(pair.weight)
    return [FrameSupport(int(c), int(n)) for c, n in zip(counts, inliers, strict=True)]

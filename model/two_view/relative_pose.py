"""A pair's relative pose with poselib's LO-RANSAC (the 5-point solver, then bundle refinement on the inliers).

The same PairGeometry as epipolar.pair_geometry (OpenCV's MAGSAC++), so the two solvers are interchangeable
wherever a pair is scored; which one a caller uses is measured (docs/capture.md). poselib takes the points in
pixels with each photo's pinhole camera, and returns the second camera's pose in the first's frame
(X_b = R X_a + t), the convention of this package.
"""

from __future__ import annotations

import numpy as np
import poselib

from model.two_view.epipolar import (
    MAX_HOMOGRAPHY_RATIO,
    MIN_INLIERS,
    MIN_MATCHES,
    THRESHOLD_PX,
    PairGeometry,
    homography_inliers,
    normalised,
)
from model.two_view.features import ImageFeatures
from model.two_view.matching import ratio_matches

MAX_ITERATIONS = 10_000


def _camera(intrinsics: np.ndarray) -> dict:
    k = intrinsics
    width, height = 2.0 * k[0, 2] + 1.0, 2.0 * k[1, 2] + 1.0  # poselib reads only the parameters
    params = [k[0, 0], k[1, 1], k[0, 2], k[1, 2]]
    return {"model": "PINHOLE", "width": int(width), "height": int(height), "params": params}


def poselib_pair(
    a: ImageFeatures,
    b: ImageFeatures,
    threshold_px: float = THRESHOLD_PX,
    min_inliers: int = MIN_INLIERS,
    max_homography_ratio: float = MAX_HOMOGRAPHY_RATIO,
    matches: np.ndarray | None = None,
) -> PairGeometry:
    """Matches a to b (or takes `matches`, (M, 2) indices) and fits the relative pose; trusted when at least
    `min_inliers` matches support it and a homography does not explain them about as well."""
    focal = 0.5 * (a.intrinsics[0, 0] + b.intrinsics[0, 0])
    empty = PairGeometry(np.zeros((0, 3)), np.zeros((0, 3)), None, None, 0, focal)
    pairs = ratio_matches(a, b) if matches is None else matches
    if len(pairs) < MIN_MATCHES:
        return empty
    pa, pb = a.points[pairs[:, 0]], b.points[pairs[:, 1]]
    pose, info = poselib.estimate_relative_pose(
        pa,
        pb,
        _camera(a.intrinsics),
        _camera(b.intrinsics),
        {"max_epipolar_error": threshold_px, "max_iterations": MAX_ITERATIONS, "success_prob": 0.9999},
        {},
    )
    keep = np.asarray(info.get("inliers", []), dtype=bool)
    count = int(keep.sum()) if keep.size else 0
    if keep.size != len(pairs):
        return empty
    xa, xb = normalised(pa[keep], a.intrinsics), normalised(pb[keep], b.intrinsics)
    if count < min_inliers:
        return PairGeometry(xa, xb, None, None, count, focal)
    ratio = homography_inliers(pa, pb) / count
    if ratio >= max_homography_ratio:
        return PairGeometry(xa, xb, None, None, count, focal, ratio)
    t = np.asarray(pose.t, dtype=np.float64)
    return PairGeometry(xa, xb, np.asarray(pose.R, dtype=np.float64), t / np.linalg.norm(t), count, focal, ratio)

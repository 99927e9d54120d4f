"""The top hypothesis refined on the matches: a few Gauss-Newton steps on its robust Sampson error.

The rotation is updated on the manifold (R <- exp([w]x) R, w from the normal equations; its Jacobian by central
differences, 3 parameters); the translation is re-solved in closed form for each rotation (epipolar.py:
best_translations), since the matches fix only its direction. Residuals are the signed Sampson distances in
pixels, weighted by Cauchy's robust weights (iteratively reweighted), so a few wrong matches do not pull the
pose. A step that does not lower the robust cost is refused: the refinement never makes a hypothesis fit worse.
"""

from __future__ import annotations

import cv2
import numpy as np

from model.two_view.epipolar import PairGeometry, best_signed_sampson

STEPS = 5
_DELTA = 1e-4  # radians, the central differences' step


def _signed_sampson(rotations: np.ndarray, pair: PairGeometry) -> np.ndarray:
    """(K, M) signed Sampson distances in pixels of the pair's inliers under each of (K, 3, 3) `rotations` and its
    best translation ((M,) for one (3, 3) rotation)."""
    batch = rotations if rotations.ndim == 3 else rotations[None]
    out = pair.focal * best_signed_sampson(batch, pair.rays_a, pair.rays_b)
    return out if rotations.ndim == 3 else out[0]


def _cauchy_cost(residuals: np.ndarray, sigma_px: float) -> float:
    return float(np.log1p((residuals / sigma_px) ** 2).sum())


def _rotate(rotation: np.ndarray, omega: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(omega.reshape(3, 1))[0] @ rotation


def refine_rotation(rotation: np.ndarray, pair: PairGeometry, sigma_px: float, steps: int = STEPS) -> np.ndarray:
    """`rotation` (3, 3) moved to fit the trusted pair's inlier matches better; unchanged when it cannot."""
    if not pair.trusted or len(pair.rays_a) < 6:
        return rotation
    current = np.asarray(rotation, dtype=np.float64)
    residuals = _signed_sampson(current, pair)
    cost = _cauchy_cost(residuals, sigma_px)
    for _ in range(steps):
        # The six rotations of the central differences in one call (numpy's per-call cost dominates at M ~ 100).
        steps = np.concatenate([np.eye(3), -np.eye(3)]) * _DELTA
        moved = _signed_sampson(np.stack([_rotate(current, d) for d in steps]), pair)  # (6, M)
        jacobian = (moved[:3] - moved[3:]).T / (2 * _DELTA)  # (M, 3)
        weights = 1.0 / (1.0 + (residuals / sigma_px) ** 2)  # Cauchy's IRLS weights
        normal = jacobian.T @ (weights[:, None] * jacobian)
        gradient = jacobian.T @ (weights * residuals)
        try:
            omega = -np.linalg.solve(normal + 1e-9 * np.eye(3), gradient)
        except np.linalg.LinAlgError:
            break
        candidate = _rotate(current, omega)
        candidate_residuals = _signed_sampson(candidate, pair)
        candidate_cost = _cauchy_cost(candidate_residuals, sigma_px)
        if candidate_cost >= cost:
            break
        current, residuals, cost = candidate, candidate_residuals, candidate_cost
    return current

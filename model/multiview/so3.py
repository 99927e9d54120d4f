"""numpy front of roma's exponential and logarithm maps of SO(3) (the averaging works in numpy, float64)."""

from __future__ import annotations

import numpy as np
import roma
import torch


def exp_map(rotvecs: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors (radians) -> (..., 3, 3) rotation matrices."""
    return roma.rotvec_to_rotmat(torch.from_numpy(np.asarray(rotvecs, dtype=np.float64))).numpy()


def log_map(rotations: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 3) rotation vectors (radians; angle in [0, pi])."""
    return roma.rotmat_to_rotvec(torch.from_numpy(np.asarray(rotations, dtype=np.float64))).numpy()


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(...,) degrees between rotations a and b (..., 3, 3)."""
    return np.degrees(np.linalg.norm(log_map(np.asarray(a) @ np.swapaxes(np.asarray(b), -1, -2)), axis=-1))

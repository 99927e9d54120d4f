"""RelPose++'s camera normalisation, in the project's OpenCV convention (model/geometry.py).

A set of N world-to-camera poses (R_i, t_i) is re-expressed so that nothing about the arbitrary
SfM world frame of a capture is left:

1. origin: p, the least-squares point closest to all optical axes (RelPose++'s
   `compute_optical_axis_intersection`), i.e. roughly the object the cameras look at;
2. scale: the first camera sits at distance 1 from p;
3. rotation: the world is rotated so that camera 1's rotation is the identity (the world origin
   stays at p, so translations are unchanged by this step and t_1 = -R_1 (c_1 - p) ~ [0, 0, 1],
   exactly [0, 0, 1] when p lies on camera 1's optical axis).

Note `model.geometry.relative_to_first` is a different transform (origin at camera 1, t_1 = 0).
"""

from __future__ import annotations

import torch

from model.geometry import camera_centers


def optical_axes_point(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """The point p (3,) minimising sum_i dist(p, axis_i)^2 for N >= 2 world-to-camera poses (N, 3, 3), (N, 3).

    The optical axis of camera i passes through its centre c_i along its viewing direction, the
    third row of R_i. Parallel axes leave the system rank-deficient: the minimum-norm solution is taken.
    """
    centres = camera_centers(rotation, translation)  # (N, 3)
    directions = torch.nn.functional.normalize(rotation[:, 2, :], dim=-1)  # (N, 3)
    eye = torch.eye(3, dtype=rotation.dtype)
    projectors = eye - directions[:, :, None] * directions[:, None, :]  # (N, 3, 3): I - d d^T
    a = projectors.sum(0)
    b = (projectors @ centres[:, :, None]).sum(0)  # (3, 1)
    # pinv gives the minimum-norm least-squares answer when all axes are parallel (rank 2).
    return (torch.linalg.pinv(a.to(torch.float64)) @ b.to(torch.float64)).squeeze(-1).to(rotation.dtype)


def normalize_cameras(
    rotation: torch.Tensor, translation: torch.Tensor, eps: float = 1e-9
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """RelPose++'s normalisation of (N, 3, 3), (N, 3) OpenCV world-to-camera poses (see the module doc).

    Returns (R', t', p, scale): the normalised poses (R'_1 = I, |c'_1| = 1), the old world's point p that
    became the origin and the factor the old world was divided by. Raises ValueError if the first
    camera sits on p (scale 0: RelPose++'s degenerate case).
    """
    if rotation.ndim != 3 or rotation.shape[1:] != (3, 3) or translation.shape != (rotation.shape[0], 3):
        raise ValueError(f"need (N, 3, 3) and (N, 3) poses, got {tuple(rotation.shape)} and {tuple(translation.shape)}")
    p = optical_axes_point(rotation, translation)
    centres = camera_centers(rotation, translation)
    scale = (centres[0] - p).norm()
    if scale <= eps:
        raise ValueError("degenerate cameras: the first camera lies on the optical axes' meeting point")
    # Moving the origin to p: X_cam = R (X' + p) + t, so t' = t + R p; then divide lengths by the scale.
    t_shift = (translation + (rotation @ p[:, None]).squeeze(-1)) / scale
    r1 = rotation[:1]
    r_rel = rotation @ r1.transpose(-1, -2)  # rotating the world about the new origin keeps t unchanged
    return r_rel, t_shift, p, scale

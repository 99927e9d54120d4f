"""Rotation and camera geometry: the project's one statement of its conventions.

Conventions (everything in the project, the API included, uses these and only these):

- Quaternions are unit quaternions in **xyzw** order (scalar last), as `roma` stores them.
- Cameras are **OpenCV world-to-camera**: a world point X maps to camera coordinates
  ``X_cam = R @ X + t``; camera axes x right, y down, z forward (the viewing direction).
  The camera centre in the world is ``c = -R^T t``.
- A set of views is expressed in the frame of its **first camera**: R_1 = I, and translations are
  object-centric, scaled so that the first camera sits at distance 1 from the object, hence
  t_1 = [0, 0, 1] (RelPose++'s normalisation, adopted by ADen).
- The relative rotation from view i to view j is ``R_ij = R_j @ R_i^T`` (it maps camera-i
  coordinates of a direction to camera-j coordinates).
- A pose as a flat vector (what the discriminator embeds) is ``[R row-major (9), t (3)]``.

The maths itself is `roma`'s (a small, well-tested pure-PyTorch library); this module only fixes
which of its functions and orders we use, and adds the few camera helpers roma does not have.
"""

from __future__ import annotations

import roma
import torch

QUATERNION_ORDER = "xyzw"
CAMERA_CONVENTION = (
    "OpenCV world-to-camera: X_cam = R @ X_world + t; camera axes x right, y down, z forward; "
    "poses relative to the first image (R_1 = identity, t_1 = [0, 0, 1], object-centric translation, "
    f"unit distance from the first camera to the object); quaternions {QUATERNION_ORDER}."
)

# Clamping the asin's argument just below 1 keeps the gradient finite near pi.
_GEODESIC_CLAMP = 1.0 - 1e-7


def normalize_quaternion(q: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Scales raw 4-vectors (..., 4) to unit norm; a zero vector maps to the identity, not NaN."""
    norm = q.norm(dim=-1, keepdim=True)
    identity = torch.zeros_like(q)
    identity[..., 3] = 1.0
    return torch.where(norm > eps, q / norm.clamp_min(eps), identity)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyzw quaternions, any non-zero norm -> (..., 3, 3) rotation matrices."""
    return roma.unitquat_to_rotmat(normalize_quaternion(q))


def matrix_to_quaternion(rotation: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 4) unit xyzw quaternions with w >= 0."""
    q = roma.rotmat_to_unitquat(rotation)
    return torch.where(q[..., 3:4] < 0, -q, q)


def geodesic_distance(r1: torch.Tensor, r2: torch.Tensor) -> torch.Tensor:
    """Angle in radians, in [0, pi], of r1^T r2 for (..., 3, 3) rotations (broadcasting). For metrics.

    Uses |R2 - R1|_F = 2 sqrt(2) sin(angle / 2), which is accurate near zero, unlike arccos of the trace.
    Computed in float64: in float32 the formula loses up to 0.04 deg near pi. Its gradient is infinite
    at pi: train with `geodesic_loss`.
    """
    return roma.rotmat_geodesic_distance(r1.double(), r2.double(), clamping=1.0).to(r1.dtype)


def geodesic_loss(r1: torch.Tensor, r2: torch.Tensor) -> torch.Tensor:
    """`geodesic_distance` with finite gradients everywhere, for training (at most 0.05 deg low near pi)."""
    return roma.rotmat_geodesic_distance(r1, r2, clamping=_GEODESIC_CLAMP)


def relative_rotation(r_i: torch.Tensor, r_j: torch.Tensor) -> torch.Tensor:
    """R_ij = R_j R_i^T: maps camera-i coordinates to camera-j coordinates (world-to-camera R)."""
    return r_j @ r_i.transpose(-1, -2)


def pairwise_relative_rotations(rotations: torch.Tensor) -> torch.Tensor:
    """(..., N, 3, 3) -> (..., N, N, 3, 3) with entry [i, j] = R_ij = R_j R_i^T."""
    return rotations.unsqueeze(-4) @ rotations.unsqueeze(-3).transpose(-1, -2)


def random_rotations(
    n: int | tuple[int, ...], generator: torch.Generator | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Rotations drawn uniformly (Haar measure) from SO(3), shape (*n, 3, 3)."""
    size = (n,) if isinstance(n, int) else tuple(n)
    return roma.random_rotmat(size, dtype=dtype, generator=generator)


def perturbed_rotations(rotations: torch.Tensor, min_deg: float, max_deg: float, count: int) -> torch.Tensor:
    """(..., 3, 3) rotations -> (..., count, 3, 3): each turned about a uniformly random axis by an angle drawn
    uniformly from [min_deg, max_deg] (so its geodesic distance to the original is that angle)."""
    shape = (*rotations.shape[:-2], count)
    axes = torch.nn.functional.normalize(torch.randn(*shape, 3, device=rotations.device), dim=-1)
    angles = torch.empty(shape, device=rotations.device).uniform_(min_deg, max_deg).deg2rad()
    turns = roma.rotvec_to_rotmat((axes * angles[..., None]).to(rotations.dtype))
    return rotations.unsqueeze(-3) @ turns


def camera_centers(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """World positions c = -R^T t of world-to-camera poses: (..., 3, 3), (..., 3) -> (..., 3)."""
    return -(rotation.transpose(-1, -2) @ translation.unsqueeze(-1)).squeeze(-1)


def relative_to_first(rotation: torch.Tensor, translation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Re-expresses (..., N) world-to-camera poses in the frame of camera 1 (R_1 becomes I).

    The new world is camera 1's coordinate frame: R_i' = R_i R_1^T, t_i' = t_i - R_i' t_1.
    Scale and origin (object-centric translation) are the data pipeline's business.
    """
    r1, t1 = rotation[..., :1, :, :], translation[..., :1, :]
    rel = rotation @ r1.transpose(-1, -2)
    t = translation - (rel @ t1.unsqueeze(-1)).squeeze(-1)
    return rel, t


def pose_to_vector(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3), (..., 3) -> (..., 12) = [R row-major, t]."""
    return torch.cat([rotation.flatten(-2), translation], dim=-1)


def canonical_pose(dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """The first image's pose by definition: identity rotation, translation [0, 0, 1]."""
    return torch.eye(3, dtype=dtype), torch.tensor([0.0, 0.0, 1.0], dtype=dtype)


def umeyama_alignment(source: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Similarity (s, R, t) minimising sum |s R x + t - y|^2 over point pairs (..., K, 3).

    Umeyama's closed form with the reflection (SVD sign) fix, from roma. Returns (scale, R, t).
    """
    rotation, translation, scale = roma.rigid_points_registration(source, target, compute_scaling=True)
    return scale, rotation, translation


def apply_similarity(scale: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor, points: torch.Tensor):
    """s R x + t for points (..., K, 3) and a similarity from `umeyama_alignment`."""
    return scale[..., None, None] * points @ rotation.transpose(-1, -2) + translation.unsqueeze(-2)


# PyTorch3D (CO3D's convention) uses row vectors, X_cam = X_world @ R + T, with camera axes
# x left, y up, z forward. Flipping x and y turns its camera frame into OpenCV's.
_P3D_TO_OPENCV_AXES = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))


def opencv_from_pytorch3d(r_p3d: torch.Tensor, t_p3d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """PyTorch3D/CO3D extrinsics (..., 3, 3), (..., 3) -> OpenCV world-to-camera (R, t)."""
    flip = _P3D_TO_OPENCV_AXES.to(r_p3d)
    return flip @ r_p3d.transpose(-1, -2), t_p3d @ flip


def pytorch3d_from_opencv(r_cv: torch.Tensor, t_cv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of `opencv_from_pytorch3d`."""
    flip = _P3D_TO_OPENCV_AXES.to(r_cv)
    return (flip @ r_cv).transpose(-1, -2), t_cv @ flip


def pairwise_quaternion_distance(qa: torch.Tensor, qb: torch.Tensor) -> torch.Tensor:
    """Geodesic angles (..., A, B) between unit quaternions (..., A, 4) and (..., B, 4).

    2 acos |<qa, qb>| as one matrix product: far cheaper than comparing A x B rotation matrices.
    Not for gradients (acos is steep near 0); use `geodesic_distance` there.
    """
    dots = (qa @ qb.transpose(-1, -2)).abs().clamp(max=1.0)
    return 2.0 * torch.acos(dots)


# Super-Fibonacci spirals (Alexa, CVPR 2022): n well-spread rotations for any n, no dependencies.
_SF_PHI = 2.0**0.5
_SF_PSI = 1.533751168755204288118041


def super_fibonacci_rotations(n: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """n rotations (n, 3, 3) spread nearly uniformly over SO(3): the uniform grid of RelPose-style baselines."""
    s = torch.arange(n, dtype=torch.float64) + 0.5
    r, big_r = torch.sqrt(s / n), torch.sqrt(1.0 - s / n)
    alpha, beta = 2.0 * torch.pi * s / _SF_PHI, 2.0 * torch.pi * s / _SF_PSI
    q = torch.stack([r * torch.sin(alpha), r * torch.cos(alpha), big_r * torch.sin(beta), big_r * torch.cos(beta)], -1)
    return quaternion_to_matrix(q).to(dtype)

"""Metrics exactly as RelPose++ / ADen compute them (shared/reference/protocol.md).

Rotation: over all ordered pairs i != j of a set, the angle between the predicted and ground-truth
relative rotations; Acc@k is the share of pairs under k degrees. Camera centres: the predicted centres
are aligned to the ground truth by a similarity (Umeyama); a centre is correct when its error is under
a fraction (0.1 and 0.2 reported) of the scene scale, the largest distance from the centroid of the
ground-truth centres to any of them. With N = 2 any two points align exactly (100%, as the paper notes).
"""

from __future__ import annotations

import math

import roma
import torch

from model.geometry import apply_similarity, camera_centers, geodesic_distance, pairwise_relative_rotations
from model.geometry import umeyama_alignment as umeyama

ROTATION_THRESHOLDS_DEG = (5, 10, 15, 30)
CENTRE_THRESHOLDS = (0.1, 0.2)


def pairwise_rotation_errors(predicted: torch.Tensor, ground_truth: torch.Tensor) -> torch.Tensor:
    """(N, 3, 3) world-to-camera rotations of one set -> (N (N - 1),) errors in degrees over ordered pairs."""
    n = predicted.shape[0]
    errors = geodesic_distance(pairwise_relative_rotations(predicted), pairwise_relative_rotations(ground_truth))
    off_diagonal = ~torch.eye(n, dtype=torch.bool)
    return errors[off_diagonal].rad2deg()


def pairwise_symmetric_rotation_errors(
    predicted: torch.Tensor, ground_truth: torch.Tensor, symmetry: dict | None, axes: torch.Tensor | None
) -> torch.Tensor:
    """`pairwise_rotation_errors` up to the object's symmetry: for pair (i, j), the distance from the predicted
    R_ij to the nearest of the equivalent rotations Rot(a_j, g) R_ij, a_j the symmetry axis in camera j.

    `symmetry`: a record of model/data/symmetry.py (None or kind "none": the plain errors); `axes` (N, 3): its
    axis in each frame's camera coordinates (CO3DDataset's "symmetry_axes").
    """
    kind = (symmetry or {}).get("kind", "none")
    if kind == "none":
        return pairwise_rotation_errors(predicted, ground_truth)
    n = predicted.shape[0]
    off_diagonal = ~torch.eye(n, dtype=torch.bool)
    if kind == "spherical":
        return torch.zeros(n * (n - 1), dtype=predicted.dtype)
    # D = P G^T in camera j's coordinates; the error is min over g of angle(Rot(a_j, g)^T D).
    rel_pred = pairwise_relative_rotations(predicted.double())[off_diagonal]
    rel_gt = pairwise_relative_rotations(ground_truth.double())[off_diagonal]
    a = axes.double()[None, :, :].expand(n, n, 3)[off_diagonal]  # a_j
    return _symmetric_angles(rel_pred @ rel_gt.transpose(-1, -2), a, symmetry).to(predicted.dtype)


def _symmetric_angles(d: torch.Tensor, axes: torch.Tensor, symmetry: dict) -> torch.Tensor:
    """(P, 3, 3) D = predicted R_ij times the true R_ij's transpose, (P, 3) the axis in camera j -> (P,) degrees:
    min over the symmetry's turns g of angle(Rot(a_j, g)^T D), for a continuous or k-fold symmetry."""
    a = torch.nn.functional.normalize(axes, dim=-1)
    if symmetry["kind"] == "continuous":
        # With D's quaternion (v, w): the best twist about a leaves the angle 2 atan2(|v x a|, |(w, v . a)|).
        q = roma.rotmat_to_unitquat(d)
        along = (q[:, :3] * a).sum(-1)
        across = (q[:, :3].square().sum(-1) - along.square()).clamp_min(0).sqrt()
        return (2 * torch.atan2(across, torch.hypot(q[:, 3], along))).rad2deg()
    turns = symmetry_turns(symmetry, a)  # (P, k, 3, 3)
    return geodesic_distance(turns, d[:, None]).min(dim=1).values.rad2deg()


def symmetry_turns(symmetry: dict | None, axes: torch.Tensor, continuous_steps: int = 12) -> torch.Tensor:
    """(P, 3) axes -> (P, k, 3, 3) the rotations about each axis that leave the object unchanged: k of a k-fold
    symmetry, `continuous_steps` evenly spaced ones of a continuous symmetry (a sample of the circle), the
    identity alone for a well-posed object."""
    kind = (symmetry or {}).get("kind", "none")
    if kind == "spherical":
        raise ValueError("a spherical symmetry has no finite set of turns: every rotation is one")
    k = {"none": 1, "continuous": continuous_steps}.get(kind) or int(symmetry["order"])  # type: ignore[index]
    angles = torch.arange(k, dtype=axes.dtype) * (2 * math.pi / k)
    a = torch.nn.functional.normalize(axes, dim=-1)
    return roma.rotvec_to_rotmat(a[:, None, :] * angles[None, :, None])


def symmetric_errors_to_reference(
    candidates: torch.Tensor, truth: torch.Tensor, symmetry: dict | None, axis: torch.Tensor
) -> torch.Tensor:
    """(K, 3, 3) candidate relative rotations R_1i (an image's modes), (3, 3) the true R_1i, (3,) the symmetry axis
    in camera i -> (K,) each candidate's symmetry-aware error in degrees (the plain error for well-posed objects)."""
    kind = (symmetry or {}).get("kind", "none")
    candidates, truth = candidates.double(), truth.double()
    if kind == "none":
        return geodesic_distance(candidates, truth[None]).rad2deg()
    if kind == "spherical":
        return torch.zeros(len(candidates), dtype=torch.float64)
    d = candidates @ truth.transpose(-1, -2)
    return _symmetric_angles(d, axis.double().expand(len(candidates), 3), symmetry)  # type: ignore[arg-type]


def symmetry_coverage(
    candidates: torch.Tensor, truth: torch.Tensor, symmetry: dict | None, axis: torch.Tensor, degrees: float = 15.0
) -> float:
    """The share of the rotations equivalent to the true R_1i (symmetry_turns of it) that some candidate lies
    within `degrees` of: 1 when an image's modes name every right answer, 1/k when they name one of k. For a
    well-posed object, whether a candidate finds the truth; for a spherical one, 1 (every rotation is right)."""
    if (symmetry or {}).get("kind") == "spherical":
        return 1.0
    equivalents = symmetry_turns(symmetry, axis.double()[None])[0] @ truth.double()  # (k, 3, 3)
    errors = geodesic_distance(candidates.double()[:, None], equivalents[None]).rad2deg()  # (K, k)
    return (errors.min(dim=0).values < degrees).double().mean().item()


def prior_rotation_errors(ground_truth: torch.Tensor) -> torch.Tensor:
    """The errors of the prior: the identity as every relative rotation (what a model that ignores the photos
    gets right when the cameras barely move)."""
    identity = torch.eye(3, dtype=ground_truth.dtype).expand_as(ground_truth)
    return pairwise_rotation_errors(identity, ground_truth)


def camera_centre_errors(
    predicted_rotations: torch.Tensor,
    predicted_translations: torch.Tensor,
    gt_rotations: torch.Tensor,
    gt_translations: torch.Tensor,
) -> torch.Tensor:
    """(N,) camera-centre errors as fractions of the scene scale, after a similarity alignment."""
    predicted = camera_centers(predicted_rotations, predicted_translations).double()
    truth = camera_centers(gt_rotations, gt_translations).double()
    scale, rotation, translation = umeyama(predicted, truth)
    aligned = apply_similarity(scale, rotation, translation, predicted)
    scene_scale = (truth - truth.mean(0)).norm(dim=-1).max()
    return ((aligned - truth).norm(dim=-1) / scene_scale).float()


def accuracy(errors: torch.Tensor, threshold: float) -> float:
    """Share of `errors` below `threshold`, as a percentage."""
    return 100.0 * (errors < threshold).float().mean().item() if errors.numel() else float("nan")

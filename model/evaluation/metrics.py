"""Metrics exactly as RelPose++ / ADen compute them (shared/reference/protocol.md).

Rotation: over all ordered pairs i != j of a set, the angle between the predicted and ground-truth
relative rotations; Acc@k is the share of pairs under k degrees. Camera centres: the predicted centres
are aligned to the ground truth by a similarity (Umeyama); a centre is correct when its error is under
a fraction (0.1 and 0.2 reported) of the scene scale, the largest distance from the centroid of the
ground-truth centres to any of them. With N = 2 any two points align exactly (100%, as the paper notes).
"""

from __future__ import annotations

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

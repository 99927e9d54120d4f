"""The evaluation metrics on cases worked out by hand."""

import math

import pytest
import torch

from model.evaluation.metrics import accuracy, camera_centre_errors, pairwise_rotation_errors
from model.geometry import quaternion_to_matrix, random_rotations


def rot_z(degrees: float) -> torch.Tensor:
    half = math.radians(degrees) / 2
    return quaternion_to_matrix(torch.tensor([0.0, 0.0, math.sin(half), math.cos(half)]))


def test_pairwise_errors_count_every_ordered_pair_once():
    gt = torch.stack([torch.eye(3), rot_z(90), rot_z(180)])
    # The third camera is predicted 20 degrees off: pairs (1,3), (3,1), (2,3), (3,2) err by 20, the rest by 0.
    predicted = torch.stack([torch.eye(3), rot_z(90), rot_z(200)])
    errors = pairwise_rotation_errors(predicted, gt)
    assert errors.shape == (6,)
    assert sorted(errors.tolist()) == pytest.approx([0, 0, 20, 20, 20, 20], abs=1e-3)
    assert accuracy(errors, 15) == pytest.approx(100 * 2 / 6)
    assert accuracy(errors, 30) == 100.0


def test_pairwise_errors_ignore_a_global_rotation_of_the_prediction():
    gt = random_rotations(5)
    world = random_rotations(1)[0]
    assert pairwise_rotation_errors(gt @ world, gt).max() < 1e-3


def test_camera_centres_are_compared_after_a_similarity_alignment():
    gt_r = random_rotations(4, generator=torch.Generator().manual_seed(3))
    centres = torch.tensor([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
    gt_t = -(gt_r @ centres[:, :, None]).squeeze(-1)
    # Prediction: the same cameras in a world rotated, scaled by 3 and shifted: no error after alignment.
    world, shift = random_rotations(1)[0], torch.tensor([5.0, -2.0, 1.0])
    moved = 3.0 * centres @ world.T + shift
    pred_r = gt_r @ world.T
    pred_t = -(pred_r @ moved[:, :, None]).squeeze(-1)
    assert camera_centre_errors(pred_r, pred_t, gt_r, gt_t).max() < 1e-4
    # Move one predicted centre by a whole scene scale (1.0 here): the alignment spreads some of it over the
    # others, but that centre stays well past 0.2.
    moved_wrong = moved.clone()
    moved_wrong[0] += 3.0 * 1.0 * world[:, 2]
    pred_t_wrong = -(pred_r @ moved_wrong[:, :, None]).squeeze(-1)
    errors = camera_centre_errors(pred_r, pred_t_wrong, gt_r, gt_t)
    assert errors[0] > 0.2
    assert accuracy(errors, 0.2) < 100.0


def test_two_cameras_always_align():
    gt_r, pred_r = random_rotations(2), random_rotations(2)
    errors = camera_centre_errors(pred_r, torch.randn(2, 3), gt_r, torch.randn(2, 3))
    assert errors.max() < 1e-4

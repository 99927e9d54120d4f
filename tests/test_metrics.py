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


def _symmetric_case(kind: str, order: int, seed: int = 0):
    """Cameras, the world axis, and predictions turned per camera by an element of the symmetry group."""
    g = torch.Generator().manual_seed(seed)
    gt = random_rotations(5, generator=g).double()
    axis = torch.nn.functional.normalize(torch.randn(3, generator=g, dtype=torch.float64), dim=0)
    if kind == "continuous":
        angles = torch.rand(5, generator=g, dtype=torch.float64) * 2 * math.pi
    else:
        angles = torch.randint(0, order, (5,), generator=g).double() * 2 * math.pi / order
    import roma

    turns = roma.rotvec_to_rotmat(axis[None] * angles[:, None])  # world-frame symmetry elements
    if kind == "spherical":
        turns = random_rotations(5, generator=g).double()  # any rotation at all
    record = {"kind": kind, "order": order, "axis": axis.tolist()}
    return gt, gt @ turns, record, gt @ axis  # axes in each camera: R_j a_world


@pytest.mark.parametrize(("kind", "order"), [("k-fold", 4), ("k-fold", 2), ("continuous", 1), ("spherical", 1)])
def test_a_rotation_by_the_symmetry_costs_nothing_in_the_symmetry_aware_error(kind, order):
    from model.evaluation.metrics import pairwise_symmetric_rotation_errors

    gt, predicted, record, axes = _symmetric_case(kind, order)
    plain = pairwise_rotation_errors(predicted.float(), gt.float())
    aware = pairwise_symmetric_rotation_errors(predicted.float(), gt.float(), record, axes.float())
    assert aware.shape == plain.shape == (20,)
    assert aware.max() < 0.05
    assert plain.max() > 5.0  # the turns were not trivial


def test_the_symmetry_aware_error_is_the_plain_one_without_symmetry_and_the_nearest_equivalent_otherwise():
    import roma

    from model.evaluation.metrics import pairwise_symmetric_rotation_errors

    g = torch.Generator().manual_seed(4)
    gt, predicted = random_rotations(4, generator=g), random_rotations(4, generator=g)
    plain = pairwise_rotation_errors(predicted, gt)
    for record in (None, {"kind": "none", "order": 1, "axis": [0.0, 0.0, 1.0]}):
        assert torch.equal(pairwise_symmetric_rotation_errors(predicted, gt, record, None), plain)
    # Continuous: the closed form equals a brute-force search over turns about the axis of camera j.
    axis = torch.tensor([0.3, -0.5, 0.8], dtype=torch.float64)
    axes = gt.double() @ (axis / axis.norm())
    aware = pairwise_symmetric_rotation_errors(predicted, gt, {"kind": "continuous", "axis": axis.tolist()}, axes)
    thetas = torch.linspace(0, 2 * math.pi, 3601, dtype=torch.float64)
    brute = []
    for i in range(4):
        for j in range(4):
            if i != j:
                rel_gt = gt[j].double() @ gt[i].double().T
                rel_pred = predicted[j].double() @ predicted[i].double().T
                turns = roma.rotvec_to_rotmat(axes[j][None] * thetas[:, None])
                brute.append(torch.rad2deg(roma.rotmat_geodesic_distance(rel_pred[None], turns @ rel_gt)).min())
    assert torch.allclose(aware.double(), torch.stack(brute), atol=0.1)
    assert (aware <= plain + 1e-3).all()
    four_fold = {"kind": "k-fold", "order": 4, "axis": axis.tolist()}
    four = pairwise_symmetric_rotation_errors(predicted, gt, four_fold, axes)
    assert (aware <= four + 1e-3).all()
    assert (four <= plain + 1e-3).all()


def test_the_prior_is_the_identity_as_every_relative_rotation():
    from model.evaluation.metrics import prior_rotation_errors

    gt = torch.stack([torch.eye(3), rot_z(10), rot_z(-30)])
    assert sorted(prior_rotation_errors(gt).tolist()) == pytest.approx([10, 10, 30, 30, 40, 40], abs=1e-3)


@pytest.mark.parametrize(("kind", "order"), [("none", 1), ("k-fold", 2), ("k-fold", 4), ("continuous", 1)])
def test_candidates_errors_to_the_reference_equal_the_pairwise_symmetry_aware_error(kind, order):
    from model.evaluation.metrics import pairwise_symmetric_rotation_errors, symmetric_errors_to_reference

    gt, _, record, axes = _symmetric_case(kind if kind != "none" else "k-fold", max(order, 2))
    record = {**record, "kind": kind, "order": order}
    g = torch.Generator().manual_seed(9)
    candidates = random_rotations(6, generator=g).double()  # as image 1's predicted pose is the identity
    truth = gt[1] @ gt[0].T
    errors = symmetric_errors_to_reference(candidates, truth, record, axes[1])
    for k, candidate in enumerate(candidates):
        pair = pairwise_symmetric_rotation_errors(
            torch.stack([torch.eye(3, dtype=torch.float64), candidate]), gt[:2], record, axes[:2]
        )
        assert errors[k].item() == pytest.approx(pair[0].item(), abs=1e-6)  # pair (1, i): axis in camera i


def test_coverage_counts_the_equivalent_rotations_a_mode_names():
    import roma

    from model.evaluation.metrics import symmetry_coverage

    axis = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)  # the axis in camera i
    truth = rot_z(0).double() @ roma.rotvec_to_rotmat(torch.tensor([0.4, 0.0, 0.0], dtype=torch.float64))
    turn = lambda degrees: roma.rotvec_to_rotmat(axis * math.radians(degrees))  # noqa: E731
    four_fold = {"kind": "k-fold", "order": 4}
    both = torch.stack([truth, turn(180) @ truth])
    assert symmetry_coverage(both, truth, four_fold, axis) == pytest.approx(0.5)
    every = torch.stack([turn(90 * m + 5) @ truth for m in range(4)])  # each within 5 degrees of one equivalent
    assert symmetry_coverage(every, truth, four_fold, axis) == pytest.approx(1.0)
    far = torch.stack([turn(45) @ truth])  # halfway between two equivalents: names none
    assert symmetry_coverage(far, truth, four_fold, axis) == 0.0
    assert symmetry_coverage(torch.stack([truth]), truth, {"kind": "none"}, axis) == 1.0
    assert symmetry_coverage(far, truth, {"kind": "none"}, axis) == 0.0
    ring = torch.stack([turn(30 * m) @ truth for m in range(3)])  # 3 of the 12 sampled turns of a continuous one
    assert symmetry_coverage(ring, truth, {"kind": "continuous"}, axis) == pytest.approx(3 / 12)
    assert symmetry_coverage(far, truth, {"kind": "spherical"}, axis) == 1.0

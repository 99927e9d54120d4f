"""The grid baseline's chunked scoring keeps exactly the best rotations of the whole grid."""

import pytest
import torch

from model.aden import ADen
from model.config import tiny
from model.geometry import geodesic_distance, super_fibonacci_rotations
from model.grid_scoring import RotationGrid


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return ADen(tiny().model).eval()


def test_chunked_scoring_equals_scoring_the_whole_grid_at_once(model):
    features = torch.randn(2, 3, model.config.d_model)
    grid = RotationGrid(1000, chunk=96)  # chunks that do not divide the grid
    outputs = grid.heads(model, features, keep=5)
    translation = model.generator(features).translations.mean(2, keepdim=True)
    rotations = super_fibonacci_rotations(1000).expand(2, 3, -1, 3, 3)
    logits = model.discriminator(features, rotations, translation.expand(-1, -1, 1000, -1))
    expected = torch.log_softmax(logits, dim=-1).topk(5, dim=-1)
    assert torch.allclose(outputs["pred_logits"], expected.values, atol=1e-4)
    assert torch.allclose(outputs["pred_rotations"], rotations[0, 0][expected.indices], atol=1e-6)
    assert outputs["pred_translations"].shape == (2, 3, 5, 3)
    assert outputs["pred_quaternions"].shape == (2, 3, 5, 4)


def test_denser_grids_come_nearer_any_rotation():
    target = super_fibonacci_rotations(7)[3:4] @ torch.linalg.matrix_exp(
        torch.tensor([[0.0, -0.3, 0.2], [0.3, 0.0, -0.1], [-0.2, 0.1, 0.0]])
    )
    nearest = [geodesic_distance(RotationGrid(k).rotations, target).min().rad2deg() for k in (500, 5000, 50000)]
    assert nearest[0] > nearest[1] > nearest[2]
    # A ball of radius r holds (r - sin r) / pi of SO(3): 50k rotations leave about 4 degrees to the nearest.
    assert nearest[2] < 6.0


def test_a_grid_needs_at_least_one_rotation():
    with pytest.raises(ValueError, match="grid size"):
        RotationGrid(0)

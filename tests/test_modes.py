"""Pose modes on constructed hypothesis sets: how many, their masses, spreads and representatives; the flags."""

import math

import pytest
import roma
import torch

from model.geometry import geodesic_distance, matrix_to_quaternion, random_rotations, super_fibonacci_rotations
from model.modes import greedy_assignment, image_modes, looks_symmetric, mass_within, set_confidence


def about(axis, degrees: float) -> torch.Tensor:
    """The rotation by `degrees` about `axis`."""
    axis = torch.nn.functional.normalize(torch.tensor(axis, dtype=torch.float64), dim=0)
    return roma.rotvec_to_rotmat(axis * math.radians(degrees)).float()


def cluster(centre: torch.Tensor, count: int, max_deg: float, seed: int) -> torch.Tensor:
    """`count` rotations within `max_deg` of `centre` (random axes, angles up to max_deg), the centre first."""
    gen = torch.Generator().manual_seed(seed)
    axes = torch.nn.functional.normalize(torch.randn(count, 3, generator=gen), dim=-1)
    angles = torch.rand(count, generator=gen) * math.radians(max_deg)
    angles[0] = 0.0
    return roma.rotvec_to_rotmat(axes * angles[:, None]) @ centre


def modes_of(rotations: torch.Tensor, probabilities: torch.Tensor, **options):
    """One image's modes for (M, 3, 3) rotations (translations: the hypothesis index, to identify them)."""
    quaternions = matrix_to_quaternion(rotations)
    translations = torch.arange(len(rotations), dtype=torch.float32)[:, None].expand(-1, 3)
    return image_modes(quaternions[None], rotations[None], translations[None], probabilities[None], **options)[0]


def test_two_antipodal_clusters_give_two_modes_with_their_masses():
    a = torch.eye(3)
    b = about([0, 0, 1], 180.0)  # a symmetric object's second answer: half a turn about its axis
    rotations = torch.cat([cluster(a, 10, 5.0, seed=1), cluster(b, 10, 5.0, seed=2)])
    weights = torch.cat([torch.linspace(2, 1, 10) * 0.6 / torch.linspace(2, 1, 10).sum(), torch.full((10,), 0.04)])
    modes = modes_of(rotations, weights)
    assert len(modes) == 2
    assert modes.probabilities.tolist() == pytest.approx([0.6, 0.4], abs=1e-6)
    assert modes.sizes.tolist() == [10, 10]
    assert modes.translations[:, 0].tolist() == [0.0, 10.0]  # each cluster's most probable hypothesis represents it
    assert float(geodesic_distance(modes.rotations[1], b).rad2deg()) < 5.0
    assert looks_symmetric(modes)


def test_a_quaternion_and_its_negative_are_one_rotation():
    rotations = cluster(torch.eye(3), 12, 4.0, seed=3)
    quaternions = matrix_to_quaternion(rotations)
    quaternions[::2] = -quaternions[::2]  # the same rotations, the other sign
    probabilities = torch.full((12,), 1 / 12)
    translations = torch.zeros(12, 3)
    modes = image_modes(quaternions[None], rotations[None], translations[None], probabilities[None])[0]
    assert len(modes) == 1
    assert modes.sizes.tolist() == [12]


def test_one_tight_cluster_is_one_mode_holding_everything():
    rotations = cluster(about([1, 2, 3], 70.0), 50, 3.0, seed=4)
    probabilities = torch.softmax(torch.randn(50, generator=torch.Generator().manual_seed(5)), 0)
    modes = modes_of(rotations, probabilities)
    assert len(modes) == 1
    assert modes.probabilities.tolist() == pytest.approx([1.0], abs=1e-6)
    assert modes.sizes.tolist() == [50]
    assert not looks_symmetric(modes)
    quaternions = matrix_to_quaternion(rotations)[None]
    assert mass_within(quaternions, probabilities[None]).tolist() == pytest.approx([1.0], abs=1e-6)


def test_spread_is_the_probability_weighted_mean_angle_to_the_representative():
    centre = about([0, 1, 0], 40.0)
    members = [about(axis, 6.0) @ centre for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0])]
    far = about([1, 0, 0], 120.0) @ centre
    rotations = torch.stack([centre, *members, far])
    probabilities = torch.tensor([0.5, 0.1, 0.1, 0.1, 0.1, 0.1])
    modes = modes_of(rotations, probabilities)
    assert modes.probabilities.tolist() == pytest.approx([0.9, 0.1], abs=1e-6)
    assert float(modes.spreads_deg[0]) == pytest.approx(0.4 * 6.0 / 0.9, abs=1e-3)
    assert float(modes.spreads_deg[1]) == pytest.approx(0.0, abs=1e-3)


def test_members_join_the_representative_not_a_chain():
    # 0, 10 and 20 degrees along one axis: 20 is more than 15 from the representative, though 10 from its neighbour.
    rotations = torch.stack([about([0, 0, 1], d) for d in (0.0, 10.0, 20.0)])
    modes = modes_of(rotations, torch.tensor([0.5, 0.3, 0.2]))
    assert modes.probabilities.tolist() == pytest.approx([0.8, 0.2], abs=1e-6)
    assert modes.sizes.tolist() == [2, 1]
    assert not looks_symmetric(modes)  # the second mode is 20 degrees away: a broad answer, not a symmetry


def test_at_most_max_modes_above_the_floor_sorted_by_probability():
    rotations = super_fibonacci_rotations(12)  # far apart: every hypothesis is its own mode
    assert float(geodesic_distance(rotations[:, None], rotations[None]).add(torch.eye(12) * 10).min().rad2deg()) > 15
    probabilities = torch.tensor([0.04, 0.2, 0.005, 0.1, 0.15, 0.003, 0.09, 0.11, 0.12, 0.08, 0.1, 0.002])
    probabilities = probabilities / probabilities.sum()
    modes = modes_of(rotations, probabilities, max_modes=8, min_probability=0.01)
    expected = probabilities.sort(descending=True).values[:8]
    assert modes.probabilities.tolist() == pytest.approx(expected.tolist(), abs=1e-7)
    fewer = modes_of(rotations, probabilities, max_modes=8, min_probability=0.1)
    assert (fewer.probabilities >= 0.1).all()
    assert len(fewer) == int((probabilities >= 0.1).sum())
    lone = modes_of(rotations, torch.full((12,), 1 / 12), min_probability=0.5)
    assert len(lone) == 1  # the top mode always, even below the floor


def one_mode_at_a_time(quaternions: torch.Tensor, probabilities: torch.Tensor) -> list[list[int]]:
    """The greedy rule as written, for reference: the most probable unassigned takes the unassigned within 15 deg."""
    near = (quaternions @ quaternions.T).abs() >= math.cos(math.radians(15.0) / 2)
    unassigned = torch.ones(len(probabilities), dtype=torch.bool)
    modes = []
    while bool(unassigned.any()):
        rep = int(probabilities.masked_fill(~unassigned, -1.0).argmax())
        members = (near[rep] & unassigned).nonzero()[:, 0].tolist()
        modes.append([rep, *[j for j in members if j != rep]])
        unassigned[members + [rep]] = False
    return modes


@pytest.mark.parametrize("seed", range(4))
def test_the_vectorised_grouping_is_the_greedy_rule(seed):
    gen = torch.Generator().manual_seed(seed)
    centres = random_rotations(6, generator=gen)
    rotations = torch.cat([cluster(c, 40, 25.0, seed=seed * 10 + k) for k, c in enumerate(centres)])
    rotations = torch.cat([rotations, random_rotations(60, generator=gen)])
    probabilities = torch.softmax(torch.randn(len(rotations), generator=gen) * 2, 0)
    quaternions = matrix_to_quaternion(rotations)
    assignment, representatives = greedy_assignment(quaternions[None], probabilities[None])
    expected = one_mode_at_a_time(quaternions, probabilities)
    assert len(expected) > 20  # many overlapping neighbourhoods, not a few separate clusters
    assert representatives[0].tolist() == [mode[0] for mode in expected]
    for k, mode in enumerate(expected):
        assert sorted((assignment[0] == k).nonzero()[:, 0].tolist()) == sorted(mode)
    masses = torch.zeros(len(expected)).scatter_add_(0, assignment[0], probabilities)
    kept = masses.sort(descending=True).values[:8]
    assert modes_of(rotations, probabilities).probabilities.tolist() == pytest.approx(kept[kept >= 0.01].tolist())


def test_images_grouped_together_equal_each_alone():
    gen = torch.Generator().manual_seed(7)
    rotations = random_rotations((3, 80), generator=gen)
    quaternions = matrix_to_quaternion(rotations)
    probabilities = torch.softmax(torch.randn(3, 80, generator=gen) * 3, -1)
    translations = torch.randn(3, 80, 3, generator=gen)
    together = image_modes(quaternions, rotations, translations, probabilities)
    for i in range(3):
        alone = image_modes(
            quaternions[i : i + 1], rotations[i : i + 1], translations[i : i + 1], probabilities[i : i + 1]
        )
        assert torch.equal(together[i].probabilities, alone[0].probabilities)
        assert torch.equal(together[i].translations, alone[0].translations)
        assert float(together[i].probabilities.sum()) <= 1 + 1e-6


def test_mass_within_counts_the_hypotheses_near_the_top_one():
    rotations = torch.stack([about([0, 1, 0], d) for d in (0.0, 14.0, 16.0, 90.0)])
    probabilities = torch.tensor([[0.4, 0.1, 0.3, 0.2]])
    assert mass_within(matrix_to_quaternion(rotations)[None], probabilities).tolist() == pytest.approx([0.5])


def test_a_close_second_mode_is_not_a_symmetry_nor_a_light_far_one():
    base = torch.eye(3)
    close = modes_of(torch.stack([base, about([1, 0, 0], 30.0)]), torch.tensor([0.55, 0.45]))
    assert len(close) == 2
    assert not looks_symmetric(close)
    light = modes_of(torch.stack([base, about([1, 0, 0], 180.0)]), torch.tensor([0.75, 0.25]))
    assert not looks_symmetric(light)  # 0.25 < half of 0.75
    far = modes_of(torch.stack([base, about([1, 0, 0], 180.0)]), torch.tensor([0.6, 0.4]))
    assert looks_symmetric(far)


def test_set_confidence_is_the_least_certain_image_after_the_first():
    assert set_confidence([1.0, 0.7, 0.2, 0.9]) == 0.2
    assert set_confidence([1.0, 0.35]) == 0.35

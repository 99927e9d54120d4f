"""Rotation averaging on synthetic view graphs: noise, wrong pairs, components."""

import numpy as np
import pytest

from model.multiview.averaging import PairRotation, average_rotations, spanning_tree, triangle_votes
from model.multiview.so3 import angle_deg, exp_map


def _walk(frames: int, step_deg: float = 10.0) -> np.ndarray:
    """Rotations of a walk-around: frame i turned by i * step about the vertical axis, with some tilt."""
    angles = np.radians(step_deg) * np.arange(frames)
    rotvecs = np.stack([0.1 * np.sin(angles), angles, np.zeros(frames)], axis=-1)
    rotations = exp_map(rotvecs)
    return rotations @ rotations[0].T  # frame 0 is the identity


def _pairs(truth: np.ndarray, span: int, noise_deg: float, rng, loop: bool = False) -> list[PairRotation]:
    """Each frame with the next `span`; with `loop`, the last frames with the first too (the walk closes)."""
    pairs, frames = [], len(truth)
    for a in range(frames):
        for b in range(a + 1, a + span + 1):
            if b >= frames and not loop:
                break
            i, j = sorted((a, b % frames))
            noise = exp_map(rng.normal(scale=np.radians(noise_deg), size=3))
            pairs.append(PairRotation(i, j, noise @ truth[j] @ truth[i].T, 100.0))
    return pairs


def test_noisy_pairs_average_closer_to_the_truth_than_the_chain():
    rng = np.random.default_rng(0)
    truth = _walk(36)
    pairs = _pairs(truth, 3, 1.0, rng, loop=True)
    averaged = average_rotations(36, pairs)
    chained, _ = spanning_tree(36, pairs)
    assert averaged.reached.all()
    error, chain_error = angle_deg(averaged.rotations, truth), angle_deg(chained, truth)
    assert error.max() < 2.0
    assert error.mean() < 0.5 * chain_error.mean()


def test_wrong_pairs_lose_their_say():
    rng = np.random.default_rng(1)
    truth = _walk(36)
    pairs = _pairs(truth, 3, 1.0, rng, loop=True)
    wrong = rng.choice(len(pairs), size=len(pairs) // 6, replace=False)
    for k in wrong:  # repeated texture: a confident pair 30 to 180 degrees off, about any axis
        p, axis = pairs[k], rng.normal(size=3)
        error = exp_map(axis / np.linalg.norm(axis) * np.radians(rng.uniform(30.0, 180.0)))
        pairs[k] = PairRotation(p.i, p.j, error @ p.rotation, 300.0)
    averaged = average_rotations(36, pairs)
    assert np.max(angle_deg(averaged.rotations, truth)) < 3.0
    assert (averaged.residual_deg[wrong] > 25.0).all()


def test_triangle_votes_mark_the_pair_that_breaks_loops():
    rng = np.random.default_rng(2)
    truth = _walk(6)
    pairs = _pairs(truth, 2, 0.5, rng)
    bad = next(k for k, p in enumerate(pairs) if (p.i, p.j) == (2, 3))
    pairs[bad] = PairRotation(2, 3, exp_map(np.array([np.pi / 3, 0.0, 0.0])) @ pairs[bad].rotation, 1000.0)
    votes = triangle_votes(pairs)
    assert votes[bad] < 0
    assert votes[bad] == votes.min()
    # The heavy wrong pair is not in the spanning tree's chain: frame 3 is reached through right pairs.
    rotations, reached = spanning_tree(6, pairs)
    assert reached.all()
    assert angle_deg(rotations[3], truth[3]) < 3.0


def test_frames_outside_the_first_frames_component_are_not_reached():
    rng = np.random.default_rng(3)
    truth = _walk(8)
    pairs = [p for p in _pairs(truth, 2, 0.5, rng) if (p.i < 4) == (p.j < 4)]  # two components
    averaged = average_rotations(8, pairs)
    assert averaged.reached.tolist() == [True] * 4 + [False] * 4
    np.testing.assert_allclose(averaged.rotations[4:], np.tile(np.eye(3), (4, 1, 1)))


def test_a_warm_start_gives_the_same_solution():
    rng = np.random.default_rng(4)
    truth = _walk(20)
    pairs = _pairs(truth, 3, 2.0, rng)
    cold = average_rotations(20, pairs)
    initial = cold.rotations.copy()
    initial[-1] = np.nan  # a new frame, unknown yet
    warm = average_rotations(20, pairs, initial=initial)
    assert np.max(angle_deg(warm.rotations, cold.rotations)) < 0.1


@pytest.mark.parametrize("frames", [1, 2])
def test_tiny_graphs(frames):
    truth = _walk(frames)
    pairs = [PairRotation(0, 1, truth[1], 50.0)] if frames == 2 else []
    averaged = average_rotations(frames, pairs)
    assert averaged.reached.all()
    assert np.max(angle_deg(averaged.rotations, truth)) < 1e-6

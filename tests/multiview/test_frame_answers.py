"""A capture frame's answer (model/multiview/frame_answers.py): listed by descending probability, its first the
answer, whether the matches reach the frame or not."""

from __future__ import annotations

import math

import torch

from model.geometry import matrix_to_quaternion, quaternion_to_matrix, random_rotations
from model.multiview.frame_answers import SupportModel, frame_answer
from model.multiview.support import FrameSupport
from model.postprocess import rank_hypotheses

M = 40


def _adan_answer():
    """The model's MM answer for [frame 0, frame 1], all M hypotheses: a cluster MM prefers beside a stray the
    discriminator prefers, so the two probabilities order the list differently."""
    gen = torch.Generator().manual_seed(3)
    rotations = random_rotations((1, 2, M), generator=gen)
    centre = random_rotations(1, generator=torch.Generator().manual_seed(9))[0]
    small = quaternion_to_matrix(torch.tensor([[0.0, 0.0, math.sin(0.02), math.cos(0.02)]]) * torch.ones(5, 1))
    rotations[0, 1, :5] = small @ centre
    logits = torch.randn(1, 2, M, generator=gen)
    logits[0, 1, :5], logits[0, 1, 30] = 4.0, 4.5
    outputs = {
        "pred_rotations": rotations,
        "pred_quaternions": matrix_to_quaternion(rotations),
        "pred_translations": torch.randn(1, 2, M, 3, generator=gen),
        "pred_logits": logits,
    }
    return rank_hypotheses(outputs, top_k=M, ranking="mm", temperature=2.0, candidates=8)[0][1]


def _descends(values: torch.Tensor) -> bool:
    return bool((values[:-1] >= values[1:]).all())


def test_a_frame_the_matches_do_not_reach_keeps_the_models_list():
    adan = _adan_answer()
    answer = frame_answer(adan, None, FrameSupport(), top_k=4)
    assert not answer.reached
    assert torch.equal(answer.poses.rotations, adan.rotations[:4])
    assert torch.equal(answer.poses.probabilities, adan.probabilities[:4])
    assert torch.equal(answer.poses.discriminator_probabilities, adan.discriminator_probabilities[:4])
    assert _descends(answer.poses.probabilities)


def test_a_reached_frame_lists_the_averaged_rotation_and_the_model_by_their_joined_probability():
    adan = _adan_answer()
    assert not _descends(adan.discriminator_probabilities)  # MM's order is not the discriminator's
    support = FrameSupport(pairs=1, inliers=400)
    p = SupportModel().probability(support)
    assert 0 < p < 1
    averaged = random_rotations(1, generator=torch.Generator().manual_seed(11))[0].numpy()
    answer = frame_answer(adan, averaged, support, top_k=6)
    poses = answer.poses
    assert answer.reached
    assert len(poses.probabilities) == 6
    assert _descends(poses.probabilities)
    assert torch.equal(poses.probabilities, poses.discriminator_probabilities)
    # The averaged rotation holds its support's probability, the model's hypotheses (1 - p) of theirs.
    joined = torch.cat([torch.tensor([p]), (1 - p) * adan.discriminator_probabilities])
    assert torch.allclose(poses.probabilities, joined.sort(descending=True).values[:6])
    first_is_averaged = p >= (1 - p) * float(adan.discriminator_probabilities.max())
    assert first_is_averaged == torch.allclose(poses.best_rotation, torch.as_tensor(averaged, dtype=torch.float32))
    # The belief backing the answer holds the answer's own probability at least.
    assert float(poses.probabilities[0]) - 1e-6 <= poses.mass_within_15deg <= 1 + 1e-6
    assert float(poses.modes.probabilities.sum()) <= 1 + 1e-6

"""Ranking: sorted probabilities, top-k, the canonical first image, and the KDE / MM alternatives."""

import math

import pytest
import torch

from model.geometry import (
    matrix_to_quaternion,
    pairwise_quaternion_distance,
    quaternion_to_matrix,
    random_rotations,
)
from model.modes import greedy_assignment
from model.postprocess import hypothesis_log_scores, rank_hypotheses, ranking_order


def fake_outputs(batch=2, views=3, m=20, seed=0):
    gen = torch.Generator().manual_seed(seed)
    rotations = random_rotations((batch, views, m), generator=gen)
    return {
        "pred_rotations": rotations,
        "pred_quaternions": matrix_to_quaternion(rotations),
        "pred_translations": torch.randn(batch, views, m, 3, generator=gen),
        "pred_logits": torch.randn(batch, views, m, generator=gen),
    }


def test_hypotheses_come_sorted_by_probability_and_match_their_poses():
    outputs = fake_outputs()
    ranked = rank_hypotheses(outputs, top_k=5)
    probabilities = outputs["pred_logits"].softmax(-1)
    for b, images in enumerate(ranked):
        for i, image in enumerate(images[1:], start=1):
            assert len(image.probabilities) == 5
            assert (image.probabilities[:-1] >= image.probabilities[1:]).all()
            best = probabilities[b, i].argmax()
            assert image.probabilities[0].item() == pytest.approx(probabilities[b, i].max().item())
            assert torch.equal(image.best_rotation, outputs["pred_rotations"][b, i, best])
            assert torch.equal(image.best_translation, outputs["pred_translations"][b, i, best])
            assert torch.allclose(quaternion_to_matrix(image.quaternions), image.rotations, atol=1e-5)


def test_first_image_is_the_canonical_frame_and_padding_is_dropped():
    mask = torch.tensor([[True, True, True], [True, True, False]])
    ranked = rank_hypotheses(fake_outputs(), mask, top_k=3)
    assert [len(images) for images in ranked] == [3, 2]
    for images in ranked:
        reference = images[0]
        assert torch.equal(reference.rotations, torch.eye(3)[None])
        assert torch.equal(reference.translations, torch.tensor([[0.0, 0.0, 1.0]]))
        assert reference.probabilities.tolist() == [1.0]


def test_top_k_larger_than_m_returns_all_and_zero_is_refused():
    ranked = rank_hypotheses(fake_outputs(m=4), top_k=10)
    assert len(ranked[0][1].probabilities) == 4
    assert ranked[0][1].probabilities.sum().item() == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(ValueError, match="top_k"):
        rank_hypotheses(fake_outputs(), top_k=0)


def test_kde_ranking_prefers_the_densest_cluster_over_isolated_samples():
    # 5 hypotheses within a few degrees of one rotation, 15 scattered: KDE must rank the cluster first,
    # even though the discriminator's logits (all equal) say nothing.
    outputs = fake_outputs(batch=1, views=2, m=20)
    centre = random_rotations(1, generator=torch.Generator().manual_seed(9))[0]
    small = quaternion_to_matrix(torch.tensor([[0.0, 0.0, math.sin(0.02), math.cos(0.02)]]) * torch.ones(5, 1))
    outputs["pred_rotations"][0, 1, :5] = small @ centre
    outputs["pred_quaternions"] = matrix_to_quaternion(outputs["pred_rotations"])
    outputs["pred_logits"].zero_()
    for ranking in ("kde", "mm"):
        scores = hypothesis_log_scores(outputs, ranking)[0, 1]
        assert set(scores.topk(5).indices.tolist()) == set(range(5)), ranking


def test_unknown_ranking_is_refused():
    with pytest.raises(ValueError, match="unknown ranking"):
        hypothesis_log_scores(fake_outputs(), "vote")


def test_mm_at_candidates_is_the_full_mm_there_and_unscored_elsewhere():
    outputs = fake_outputs(m=40, seed=3)
    full = hypothesis_log_scores(outputs, "mm")
    scores = hypothesis_log_scores(outputs, "mm", candidates=8)
    candidates = outputs["pred_logits"].topk(8, dim=-1).indices
    assert torch.allclose(scores.gather(-1, candidates), full.gather(-1, candidates), atol=1e-5)
    assert (scores.isinf().sum(-1) == 40 - 8).all()
    # As many candidates as hypotheses is the full MM.
    assert torch.equal(hypothesis_log_scores(outputs, "mm", candidates=40), full)
    with pytest.raises(ValueError, match="candidates"):
        hypothesis_log_scores(outputs, "mm", candidates=0)


def test_mm_orders_the_answers_by_its_share_of_the_density_and_keeps_the_discriminators_beside():
    outputs = fake_outputs(m=40, seed=3)
    # Image (0, 1): five hypotheses within a few degrees of one rotation, each a little less likely to the
    # discriminator than one stray hypothesis: MM prefers the cluster, the discriminator the stray.
    centre = random_rotations(1, generator=torch.Generator().manual_seed(9))[0]
    small = quaternion_to_matrix(torch.tensor([[0.0, 0.0, math.sin(0.02), math.cos(0.02)]]) * torch.ones(5, 1))
    outputs["pred_rotations"][0, 1, :5] = small @ centre
    outputs["pred_quaternions"] = matrix_to_quaternion(outputs["pred_rotations"])
    outputs["pred_logits"][0, 1, :5], outputs["pred_logits"][0, 1, 30] = 4.0, 4.5
    scores = hypothesis_log_scores(outputs, "mm", candidates=8)
    probabilities = (outputs["pred_logits"] / 0.7).softmax(-1)
    ranked = rank_hypotheses(outputs, top_k=12, ranking="mm", temperature=0.7, candidates=8)
    for b, images in enumerate(ranked):
        for i, image in enumerate(images[1:], start=1):
            order = scores[b, i].argsort(descending=True)[:8]
            # The 8 candidates first, in MM's order; then the others by the discriminator.
            assert torch.equal(image.rotations[:8], outputs["pred_rotations"][b, i, order])
            rest = probabilities[b, i].clone()
            rest[order] = -1.0
            assert torch.equal(image.rotations[8:], outputs["pred_rotations"][b, i, rest.topk(4).indices])
            # Each candidate's probability is its share of the density over the 8 (summing to 1), the unscored 0.
            shares = scores[b, i, order].softmax(-1)
            assert torch.allclose(image.probabilities, torch.cat([shares, torch.zeros(4)]), atol=1e-6)
            assert image.probabilities[:8].sum().item() == pytest.approx(1.0, abs=1e-6)
            listed = [*order, *rest.topk(4).indices]
            assert torch.allclose(image.discriminator_probabilities, probabilities[b, i, listed])
            # The belief backing the answer is the discriminator's mass near MM's best, not near its own top-1.
            near = pairwise_quaternion_distance(
                outputs["pred_quaternions"][b, i, order[:1]], outputs["pred_quaternions"][b, i]
            )
            mass = probabilities[b, i][near[0] < math.radians(15)].sum().item()
            assert image.mass_within_15deg == pytest.approx(mass, abs=1e-5)
    # The modes are grouped in the ranking's order: MM's best represents the first mode found.
    quaternions = outputs["pred_quaternions"].flatten(0, 1)
    order = ranking_order(scores, outputs["pred_logits"]).flatten(0, 1)
    _, representatives = greedy_assignment(quaternions, probabilities.flatten(0, 1), order=order)
    assert torch.equal(representatives[:, 0], order[:, 0])
    _, by_probability = greedy_assignment(quaternions, probabilities.flatten(0, 1))
    assert by_probability[1, 0] == 30  # image (0, 1): the discriminator's stray
    assert order[1, 0] < 5  # MM's pick is in the cluster


@pytest.mark.parametrize(("ranking", "candidates"), [("discriminator", None), ("kde", None), ("mm", None), ("mm", 8)])
def test_every_ranking_lists_its_hypotheses_by_descending_probability_its_best_first(ranking, candidates):
    # A cluster the density rankings prefer, and one stray the discriminator prefers (as in the test above).
    outputs = fake_outputs(m=40, seed=3)
    centre = random_rotations(1, generator=torch.Generator().manual_seed(9))[0]
    small = quaternion_to_matrix(torch.tensor([[0.0, 0.0, math.sin(0.02), math.cos(0.02)]]) * torch.ones(5, 1))
    outputs["pred_rotations"][0, 1, :5] = small @ centre
    outputs["pred_quaternions"] = matrix_to_quaternion(outputs["pred_rotations"])
    outputs["pred_logits"][0, 1, :5], outputs["pred_logits"][0, 1, 30] = 4.0, 4.5
    scores = hypothesis_log_scores(outputs, ranking, candidates=candidates)
    best = ranking_order(scores, outputs["pred_logits"])[..., 0]
    for top_k in (1, 12, 40):
        ranked = rank_hypotheses(outputs, top_k=top_k, ranking=ranking, temperature=2.0, candidates=candidates)
        for b, images in enumerate(ranked):
            for i, image in enumerate(images[1:], start=1):
                p = image.probabilities
                assert (p[:-1] >= p[1:]).all()
                assert p.min() >= 0
                assert p.sum() <= 1 + 1e-6
                # The first is the ranking's best, whatever top_k: the answer did not move.
                assert torch.equal(image.best_rotation, outputs["pred_rotations"][b, i, best[b, i]])
                assert torch.equal(p[0], p.max())
    if ranking != "discriminator":  # image (0, 1): the density's answer is not the discriminator's stray
        assert best[0, 1] < 5
        listed = rank_hypotheses(outputs, top_k=40, ranking=ranking, candidates=candidates)[0][1]
        assert not (listed.discriminator_probabilities[:-1] >= listed.discriminator_probabilities[1:]).all()

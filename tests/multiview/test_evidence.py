"""Every pair of a set as the ranking's evidence (model/multiview/evidence.py): synthetic pairs with known
rotations, averaged, then through the predictor's geometry hook as a unary request with geometry on has them."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("cv2")
pytest.importorskip("scipy")

from model.multiview.evidence import set_evidence  # noqa: E402
from model.multiview.so3 import angle_deg  # noqa: E402
from model.two_view.epipolar import rotation_log_likelihood  # noqa: E402
from tests.two_view_pairs import small_predictor, synthetic_pair, untrusted_pair  # noqa: E402


def _rotation(axis, degrees: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    axis = np.asarray(axis, np.float64)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.radians(degrees)).as_matrix()


# Photo 0's camera coordinates to photo i's (photo 0 the reference).
TRUTHS = [np.eye(3), _rotation([0.2, 1, 0], 30), _rotation([0.1, 1, 0.2], 60), _rotation([1, 0, 0], 20)]


def _pair(i: int, j: int, seed: int):
    return synthetic_pair(TRUTHS[j] @ TRUTHS[i].T, [0.5, 0.1, 0.05], seed=seed)


def test_an_inverted_pair_scores_the_inverse_rotation_as_the_pair_scores_the_rotation():
    pair = _pair(0, 1, seed=1)
    back = pair.inverted()
    assert angle_deg(back.rotation, pair.rotation.T) < 1e-9
    hypotheses = np.stack([_rotation(np.random.default_rng(s).normal(size=3), 10.0 * s) for s in range(1, 6)])
    hypotheses = np.concatenate([hypotheses, pair.rotation[None]])
    forward = rotation_log_likelihood(hypotheses, pair, 2.0 / pair.focal)
    backward = rotation_log_likelihood(np.swapaxes(hypotheses, -1, -2), back, 2.0 / back.focal)
    assert np.allclose(forward, backward, atol=1e-6)
    assert forward.argmax() == len(hypotheses) - 1  # the pair's own rotation explains its matches best


def test_a_photo_without_a_pair_to_photo_1_is_reached_through_the_others_and_ranked_by_them():
    # Photo 2 shares nothing with photo 0 (its pair untrusted) but its pair with photo 1 is good; photo 3 shares
    # nothing with anyone.
    pairs = {(0, 1): _pair(0, 1, 1), (0, 2): untrusted_pair(), (1, 2): _pair(1, 2, 2)}
    pairs.update({(i, 3): untrusted_pair() for i in range(3)})
    evidence = set_evidence(4, pairs)
    assert evidence[0] is None
    assert evidence[3] is None
    assert angle_deg(evidence[1].rotation, TRUTHS[1]) < 1e-6
    assert angle_deg(evidence[2].rotation, TRUTHS[2]) < 1e-6  # chained: (0, 1) then (1, 2)
    assert [len(evidence[i].pairs) for i in (1, 2)] == [2, 1]

    from model.two_view.settings import GeometrySettings

    predictor, sets = small_predictor(counts=(4,))
    predictor.geometry_settings = GeometrySettings(
        weight=0.2, min_model_mass=0.0, min_model_ratio=0.0
    )  # an untrained model: no veto
    plain = predictor.predict_prepared(sets, top_k=3)
    guided = predictor.predict_prepared(sets, top_k=3, geometry=[evidence])[0]
    for i in (1, 2):
        assert angle_deg(guided[i].best_rotation.double().numpy(), TRUTHS[i]) < 0.1
        assert angle_deg(plain[0][i].best_rotation.double().numpy(), TRUTHS[i]) > 5.0
    # The inliers its top rotation explains, over every pair of its evidence: 200 a pair.
    assert [image.geometry_inliers for image in guided] == [None, 400, 200, 0]
    # Unreached: the model's own ranking.
    assert np.allclose(guided[3].rotations.numpy(), plain[0][3].rotations.numpy())

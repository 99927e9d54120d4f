"""Two-view geometry (model/two_view): real overlapping photos, a synthetic scene with a known pose, and pairs
that share nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from model.two_view.epipolar import MAX_HOMOGRAPHY_RATIO, pair_geometry, rotation_log_likelihood  # noqa: E402
from model.two_view.features import sift_features  # noqa: E402


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1)))


def _rotation(axis, degrees: float) -> np.ndarray:
    vector, _ = cv2.Rodrigues(np.asarray(axis, np.float64) / np.linalg.norm(axis) * math.radians(degrees))
    return vector


def _intrinsics(width: int, height: int, fov_deg: float = 60.0) -> np.ndarray:
    f = max(width, height) / (2 * math.tan(math.radians(fov_deg) / 2))
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])


def test_a_real_stereo_pair_gives_a_near_zero_rotation():
    from skimage import data

    left, right = data.stereo_motorcycle()[:2]
    k = _intrinsics(left.shape[1], left.shape[0])
    pair = pair_geometry(sift_features(left, k), sift_features(right, k))
    assert pair.trusted
    assert pair.inliers > 100
    assert _angle_deg(pair.rotation, np.eye(3)) < 5.0  # a rectified pair: the cameras are parallel
    # The identity explains the matches better than rotations 10 and 30 degrees away.
    hypotheses = np.stack([np.eye(3), _rotation([0, 1, 0], 10), _rotation([1, 0.3, 0], 30)])
    score = rotation_log_likelihood(hypotheses, pair, sigma=2.0 / k[0, 0])
    assert score[0] > score[1] > score[2]


def _two_plane_views(rotation: np.ndarray, translation: np.ndarray, size=(480, 360)):
    """Camera a (identity) and camera b (X_b = R X_a + t) looking at two photos, one on the plane Z = 4 (the
    left half of the view) in front of another on Z = 7 (one plane alone would be degenerate for E)."""
    from skimage import data

    w, h = size
    k = _intrinsics(w, h)
    # A texture pixel (u, v) of a plane at depth d sits at X = d * P [u, v, 1], P mapping 1024 px to 4 units.
    plane = np.array([[1 / 256, 0, -2], [0, 1 / 256, -2], [0, 0, 1]])
    layers = [(7.0, cv2.resize(data.coffee(), (1024, 1024))), (4.0, cv2.resize(data.astronaut(), (1024, 1024)))]
    views = []
    for r, t in ((np.eye(3), np.zeros(3)), (rotation, translation)):
        view = np.zeros((h, w, 3), np.uint8)
        for depth, texture in layers:
            texture = texture.copy()
            if depth == 4.0:
                texture[:, 512:] = 0  # the near photo covers the left half only
            # The camera sees x ~ K (R X + t) = K (d R P + t e3^T) [u, v, 1].
            homography = k @ (depth * r @ plane + np.outer(t, [0, 0, 1]))
            warped = cv2.warpPerspective(texture, homography, (w, h))
            covered = cv2.warpPerspective(np.full(texture.shape[:2], 255, np.uint8), homography, (w, h))
            if depth == 4.0:
                covered[cv2.warpPerspective((texture.sum(-1) > 0).astype(np.uint8), homography, (w, h)) == 0] = 0
            view[covered > 0] = warped[covered > 0]
        views.append(view)
    return views, k


def test_a_known_relative_pose_is_recovered_and_ranked_first():
    truth = _rotation([0.2, 1, 0.1], 12)
    (a, b), k = _two_plane_views(truth, np.array([-0.6, 0.1, 0.05]))
    pair = pair_geometry(sift_features(a, k), sift_features(b, k))
    assert pair.trusted
    assert _angle_deg(pair.rotation, truth) < 2.0
    rng = np.random.default_rng(0)
    others = [_rotation(rng.normal(size=3), d) @ truth for d in (5, 10, 20, 40, 90)]
    score = rotation_log_likelihood(np.stack([truth, *others]), pair, sigma=2.0 / k[0, 0])
    assert int(np.argmax(score)) == 0


def test_a_panned_photo_is_not_trusted_though_it_matches_well():
    """Two crops of one photo, 24 px apart (a backdrop panned behind the object, as data v2's photo renders do): a
    homography explains every match, so the essential matrix says nothing about the cameras."""
    from skimage import data

    photo = data.astronaut()
    a, b = photo[100:340, 100:420], photo[100:340, 124:444]
    k = _intrinsics(320, 240)
    features_a, features_b = sift_features(a, k), sift_features(b, k)
    loose = pair_geometry(features_a, features_b, max_homography_ratio=math.inf)
    assert loose.trusted
    assert loose.inliers > 40  # matches well (49 at 256 px)
    pair = pair_geometry(features_a, features_b)
    assert not pair.trusted
    assert pair.homography_ratio >= MAX_HOMOGRAPHY_RATIO
    # Two planes at different depths are not one homography: trusted (the recovered-pose test's scene).
    (c, d), k = _two_plane_views(_rotation([0.2, 1, 0.1], 12), np.array([-0.6, 0.1, 0.05]))
    assert pair_geometry(sift_features(c, k), sift_features(d, k)).homography_ratio < MAX_HOMOGRAPHY_RATIO


def test_photos_that_share_nothing_give_a_flat_term():
    rng = np.random.default_rng(1)
    noise_a = rng.integers(0, 255, (240, 320), dtype=np.uint8)
    noise_b = rng.integers(0, 255, (240, 320), dtype=np.uint8)
    k = _intrinsics(320, 240)
    pair = pair_geometry(sift_features(noise_a, k), sift_features(noise_b, k))
    assert not pair.trusted
    hypotheses = np.stack([np.eye(3), _rotation([0, 1, 0], 45)])
    assert np.array_equal(rotation_log_likelihood(hypotheses, pair, sigma=0.01), np.zeros(2))
    blank = np.full((240, 320), 128, np.uint8)
    assert len(sift_features(blank, k)) == 0
    assert not pair_geometry(sift_features(blank, k), sift_features(noise_a, k)).trusted


def test_features_are_found_at_full_photo_coordinates_when_the_photo_is_shrunk():
    from skimage import data

    photo = data.astronaut()  # 512 x 512
    k = _intrinsics(512, 512)
    full = sift_features(photo, k, max_side=512, max_features=4096)  # all of them: a reference
    half = sift_features(photo, k, max_side=256)
    assert len(half) > 50
    # Every point found on the shrunk photo lies within a few full-size pixels of one found at full size.
    nearest = np.min(np.linalg.norm(half.points[:, None] - full.points[None], axis=-1), axis=1)
    assert np.median(nearest) < 2.0
    assert half.points.max() > 400  # in the full photo's pixels, not the shrunk one's


# The guidance itself: these tests steer an untrained model, which believes nothing, so the model's veto is off.
UNVETOED = {"weight": 0.2, "min_model_mass": 0.0, "min_model_ratio": 0.0}


def _tiny_model_outputs(batch: int, images: int):
    import torch

    from model.aden import ADen
    from model.config import cpu

    torch.manual_seed(0)
    model = ADen(cpu().model.replace(pretrained_backbone=False, image_size=64, num_hypotheses=50)).eval()
    with torch.no_grad():
        outputs = model(torch.rand(batch, images, 3, 64, 64), torch.zeros(batch, images, 3))
    return model, outputs


def test_guided_ranking_follows_real_matches_and_leaves_unmatched_sets_alone():
    import torch
    from skimage import data

    from model.postprocess import rank_hypotheses
    from model.two_view.guidance import guide

    left, right = data.stereo_motorcycle()[:2]
    k = _intrinsics(left.shape[1], left.shape[0])
    stereo = pair_geometry(sift_features(left, k), sift_features(right, k))
    rng = np.random.default_rng(2)
    nothing = pair_geometry(
        sift_features(rng.integers(0, 255, (240, 320), dtype=np.uint8), k),
        sift_features(rng.integers(0, 255, (240, 320), dtype=np.uint8), k),
    )
    model, outputs = _tiny_model_outputs(2, 2)
    from model.two_view.settings import GeometrySettings

    guided = guide(model, outputs, [[None, stereo], [None, nothing]], GeometrySettings(**UNVETOED))
    plain, steered = rank_hypotheses(outputs), rank_hypotheses(guided)
    # An untrained model's top hypothesis is anywhere; with the matches it is the stereo pair's near-identity.
    assert _angle_deg(steered[0][1].best_rotation.double().numpy(), np.eye(3)) < 5.0
    assert _angle_deg(plain[0][1].best_rotation.double().numpy(), np.eye(3)) > 5.0
    # No matches: the same answer as without geometry (the proposal has probability 0, every bonus is 0).
    assert torch.equal(steered[1][1].rotations, plain[1][1].rotations)
    assert torch.allclose(steered[1][1].probabilities, plain[1][1].probabilities, atol=1e-6)
    assert guided["geometry_trusted"].tolist() == [[False, True], [False, False]]


def test_the_bonus_is_added_to_the_calibrated_log_probability():
    """With temperature T the ranking divides the logits by T: the logit gains T x weight x the log-likelihood, so
    that the log-probability gains weight x the log-likelihood whatever T is."""
    from skimage import data

    from model.two_view.guidance import guide
    from model.two_view.settings import GeometrySettings

    left, right = data.stereo_motorcycle()[:2]
    k = _intrinsics(left.shape[1], left.shape[0])
    stereo = pair_geometry(sift_features(left, k), sift_features(right, k))
    model, outputs = _tiny_model_outputs(1, 2)
    settings = GeometrySettings(refine=False, **UNVETOED)
    bonus = {t: guide(model, outputs, [[None, stereo]], settings, temperature=t)["pred_logits"] for t in (1.0, 4.0)}
    base = guide(
        model,
        outputs,
        [[None, stereo]],
        GeometrySettings(weight=0.0, refine=False, min_model_mass=0.0, min_model_ratio=0.0),
    )
    base = base["pred_logits"]
    gain_1, gain_4 = bonus[1.0][0, 1] - base[0, 1], bonus[4.0][0, 1] - base[0, 1]
    assert gain_1.abs().max() > 0.1  # the matches do move the logits
    assert np.allclose(gain_4.numpy(), 4.0 * gain_1.numpy(), rtol=1e-4, atol=1e-4)


def _same_answer(got, want) -> None:
    import torch

    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        assert torch.equal(a.rotations, b.rotations)
        assert torch.equal(a.quaternions, b.quaternions)
        assert torch.equal(a.translations, b.translations)
        assert torch.allclose(a.probabilities, b.probabilities, atol=1e-6)


def test_the_predictor_guides_the_sets_that_bring_pairs_and_no_others():
    from model.two_view.settings import GeometrySettings
    from tests.two_view_pairs import small_predictor, synthetic_pair

    predictor, sets = small_predictor()
    predictor.geometry_settings = GeometrySettings(**UNVETOED)
    plain = predictor.predict_prepared(sets, top_k=3)
    truth = _rotation([0.3, 1, 0.1], 25)
    guided = predictor.predict_prepared(sets, top_k=3, geometry=[[None, synthetic_pair(truth, [0.5, 0, 0.1])], None])
    assert _angle_deg(guided[0][1].best_rotation.double().numpy(), truth) < 0.1  # the pair's rotation won
    assert _angle_deg(plain[0][1].best_rotation.double().numpy(), truth) > 5.0
    assert guided[0][1].geometry_inliers == 200  # every match explained
    assert guided[0][0].geometry_inliers is None  # image 1, the reference
    _same_answer(guided[1], plain[1])  # a set without geometry in the same batch: as it was
    assert [image.geometry_inliers for image in guided[1]] == [None, None, None]
    assert [image.geometry_inliers for image in plain[0]] == [None, None]


def test_pairs_without_enough_matches_leave_the_answer_exactly_as_it_was():
    from tests.two_view_pairs import small_predictor, untrusted_pair

    predictor, sets = small_predictor()
    plain = predictor.predict_prepared(sets, top_k=4)
    pairs = [[None, untrusted_pair()], [None, untrusted_pair(), untrusted_pair()]]
    guided = predictor.predict_prepared(sets, top_k=4, geometry=pairs)
    for got, want in zip(guided, plain, strict=True):
        _same_answer(got, want)
        assert [image.geometry_inliers for image in got] == [None] + [0] * (len(got) - 1)
    with pytest.raises(ValueError, match="one \\(or None\\) per set"):
        predictor.predict_prepared(sets, geometry=[None])


def test_refinement_moves_a_nearby_rotation_onto_the_matches_and_never_makes_it_worse():
    from model.two_view.refine import _cauchy_cost, _signed_sampson, refine_rotation

    truth = _rotation([0.2, 1, 0.1], 12)
    (a, b), k = _two_plane_views(truth, np.array([-0.6, 0.1, 0.05]))
    pair = pair_geometry(sift_features(a, k), sift_features(b, k))
    assert pair.trusted
    start = _rotation([1, 0.4, -0.2], 4) @ truth  # a hypothesis 4 degrees off
    refined = refine_rotation(start, pair, sigma_px=2.0)
    assert _angle_deg(refined, truth) < 1.0 < _angle_deg(start, truth)
    assert np.allclose(refined.T @ refined, np.eye(3), atol=1e-9)  # still a rotation
    cost = [_cauchy_cost(_signed_sampson(r, pair), 2.0) for r in (start, refined)]
    assert cost[1] < cost[0]
    # The truth itself is (nearly) a fixed point: refining cannot raise its cost.
    again = refine_rotation(truth, pair, sigma_px=2.0)
    assert _cauchy_cost(_signed_sampson(again, pair), 2.0) <= _cauchy_cost(_signed_sampson(truth, pair), 2.0)
    # An untrusted pair leaves a rotation as it was.
    rng = np.random.default_rng(1)
    noise = [rng.integers(0, 255, (240, 320), dtype=np.uint8) for _ in range(2)]
    flat = pair_geometry(*(sift_features(n, _intrinsics(320, 240)) for n in noise))
    assert refine_rotation(start, flat, sigma_px=2.0) is start


def test_the_twisted_pair_fits_every_epipolar_line_but_puts_the_scene_behind_the_cameras():
    """R and its twisted pair Rot(t, 180 deg) R give the same essential matrix up to sign, so the same Sampson
    errors: only cheirality tells them apart, as it is what picks cv2.recoverPose's pose."""
    from model.two_view.epipolar import sampson_errors
    from tests.two_view_pairs import synthetic_pair

    truth, t = _rotation([0.1, 1, 0], 20), np.array([-0.8, 0.1, 0.1])
    pair = synthetic_pair(truth, t)
    unit = t / np.linalg.norm(t)
    twisted = _rotation(unit, 180) @ truth
    for sign in (1.0, -1.0):  # whichever sign the translation is given
        errors = sampson_errors(np.stack([truth, twisted]), np.stack([unit, sign * unit]), pair.rays_a, pair.rays_b)
        assert errors.max() < 1e-20
    score = rotation_log_likelihood(np.stack([truth, twisted]), pair, sigma=2.0 / pair.focal)
    assert score[0] == pytest.approx(0.0, abs=1e-6)
    # Nearly every match behind a camera, each at the cap (the few whose rays meet at under 2 sigma are not tested).
    assert score[1] <= -0.5 * 9.0 * 0.95 * pair.inliers


def test_a_given_translation_is_scored_with_its_sign_and_its_direction():
    """GeometrySettings(translation="hypothesis"): each rotation is scored with the translation its hypothesis
    implies, not the best one for it. The true pose explains every match; its translation negated puts the scene
    behind the cameras (no sign is chosen for a given translation); a translation 30 degrees off misses them."""
    from tests.two_view_pairs import synthetic_pair

    truth, t = _rotation([0.1, 1, 0], 20), np.array([-0.8, 0.1, 0.1])
    pair = synthetic_pair(truth, t)
    unit = t / np.linalg.norm(t)
    turned = _rotation([0, 0, 1], 30) @ unit
    rotations = np.stack([truth] * 3)
    score = rotation_log_likelihood(rotations, pair, 2.0 / pair.focal, translations=np.stack([3 * t, -t, turned]))
    assert score[0] == pytest.approx(0.0, abs=1e-6)  # the length of a given translation does not matter
    assert score[1] <= -0.5 * 9.0 * 0.95 * pair.inliers
    assert score[2] < -0.5 * 9.0 * 0.5 * pair.inliers
    free = rotation_log_likelihood(rotations, pair, 2.0 / pair.focal)  # its best translation: the truth's
    assert free == pytest.approx(np.zeros(3), abs=1e-6)


def test_a_winning_proposal_is_the_essential_matrix_rotation_itself_not_refined_again():
    import torch

    from model.two_view.guidance import guide
    from tests.two_view_pairs import synthetic_pair

    truth = _rotation([0.3, 1, 0.1], 25)
    pair = synthetic_pair(truth, [0.5, 0, 0.1])
    pair = type(pair)(pair.rays_a, pair.rays_b, _rotation([1, 0, 0], 2) @ truth, pair.translation, 200, pair.focal)
    model, outputs = _tiny_model_outputs(1, 2)  # an untrained model: its hypotheses are anywhere
    from model.two_view.settings import GeometrySettings

    guided = guide(model, outputs, [[None, pair]], GeometrySettings(**UNVETOED))  # refinement on, the default
    top = int(guided["pred_logits"][0, 1].argmax())
    assert top == outputs["pred_logits"].shape[-1]  # the proposal, appended last, won
    assert torch.allclose(guided["pred_rotations"][0, 1, top].double(), torch.from_numpy(pair.rotation), atol=1e-6)


def test_the_matches_are_opencvs_brute_force_mutual_ratio_matches():
    """ratio_matches computes every distance at once; the matches are those of BFMatcher's k-nearest loop."""
    from skimage import data

    from model.two_view.matching import RATIO, ratio_matches

    left, right = data.stereo_motorcycle()[:2]
    k = _intrinsics(left.shape[1], left.shape[0])
    a, b = sift_features(left, k, max_side=320), sift_features(right, k, max_side=320)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    back = {m.queryIdx: m.trainIdx for m in matcher.match(b.descriptors, a.descriptors)}
    expected = {
        (m.queryIdx, m.trainIdx)
        for m, n in matcher.knnMatch(a.descriptors, b.descriptors, k=2)
        if m.distance < RATIO * n.distance and back[m.trainIdx] == m.queryIdx
    }
    got = {tuple(pair) for pair in ratio_matches(a, b).tolist()}
    assert len(expected) > 100
    assert got == expected


def test_a_pair_with_many_inliers_is_scored_on_an_even_subset_standing_for_them_all(monkeypatch):
    from model.two_view import epipolar
    from tests.two_view_pairs import synthetic_pair

    truth = _rotation([0.1, 1, 0.2], 20)
    pair = synthetic_pair(truth, [-0.8, 0.1, 0.1], count=600)
    rng = np.random.default_rng(5)
    hypotheses = np.stack([truth] + [_rotation(rng.normal(size=3), d) @ truth for d in (0.3, 1, 3, 10, 30, 90)])
    sigma = 2.0 / pair.focal
    subset = epipolar.rotation_log_likelihood(hypotheses, pair, sigma)
    monkeypatch.setattr(epipolar, "MAX_SCORED_MATCHES", 10_000)
    every = epipolar.rotation_log_likelihood(hypotheses, pair, sigma)
    assert np.array_equal(np.argsort(subset), np.argsort(every))  # the same ranking
    assert np.allclose(subset, every, rtol=0.25, atol=1.0)  # and about the same log-likelihood


def _matrix_sampson(rotations, pair):
    """(H, M) squared Sampson distances and (H, 3) best translations written with whole matrices, as textbooks do:
    t the smallest eigenvector of sum_m ((R x_a) x x_b)((R x_a) x x_b)^T, E = [t]x R, Sampson from E x_a, E^T x_b."""
    translations, errors = [], []
    for rotation in rotations:
        rows = np.cross(pair.rays_a @ rotation.T, pair.rays_b)
        t = np.linalg.eigh(rows.T @ rows)[1][:, 0]
        essential = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ rotation
        ex_a, etx_b = pair.rays_a @ essential.T, pair.rays_b @ essential
        residual = (ex_a * pair.rays_b).sum(-1)
        errors.append(residual**2 / (ex_a[:, 0] ** 2 + ex_a[:, 1] ** 2 + etx_b[:, 0] ** 2 + etx_b[:, 1] ** 2))
        translations.append(t)
    return np.array(errors), np.array(translations)


def _reference_log_likelihood(rotations, pair, sigma, cap=9.0):
    """rotation_log_likelihood written out match by match: best translations, Sampson errors, and each match's depths
    solved by least squares (z_b x_b = z_a R x_a + t), t's sign the one with fewer matches behind."""
    errors, translations = _matrix_sampson(rotations, pair)
    out = []
    for rotation, t, error in zip(rotations, translations, errors, strict=True):
        behind = {1.0: [], -1.0: []}
        for x_a, x_b in zip(pair.rays_a, pair.rays_b, strict=True):
            ray_a = rotation @ x_a
            cos = ray_a @ x_b / np.linalg.norm(ray_a) / np.linalg.norm(x_b)
            for sign in (1.0, -1.0):
                if np.sqrt(max(0.0, 1 - cos**2)) <= np.sin(2 * sigma):  # rays too close to tell: never behind
                    behind[sign].append(False)
                    continue
                (z_a, z_b), *_ = np.linalg.lstsq(np.stack([ray_a, -x_b], axis=1), -sign * t, rcond=None)
                behind[sign].append(z_a <= 0 or z_b <= 0)
        chosen = np.array(behind[1.0] if sum(behind[1.0]) <= sum(behind[-1.0]) else behind[-1.0])
        terms = np.minimum(error / sigma**2, cap)
        terms[chosen] = cap
        out.append(-0.5 * terms.sum())
    return np.array(out)


def test_the_coordinate_wise_likelihood_equals_the_match_by_match_one_for_every_block_size(monkeypatch):
    from model.two_view import epipolar
    from tests.two_view_pairs import synthetic_pair

    truth = _rotation([0.3, 1, 0.1], 25)
    pair = synthetic_pair(truth, [-0.7, 0.2, 0.1], count=60)
    rng = np.random.default_rng(11)
    hypotheses = np.stack([truth] + [_rotation(rng.normal(size=3), d) @ truth for d in rng.uniform(1, 180, 20)])
    sigma = 2.0 / pair.focal
    want = _reference_log_likelihood(hypotheses, pair, sigma)
    assert want[0] == pytest.approx(0.0, abs=1e-6)
    assert (want[1:] < -1.0).all()
    for elements in (1, 7 * 60, 8192):  # a hypothesis a block, 7, all of them
        monkeypatch.setattr(epipolar, "_BLOCK_ELEMENTS", elements)
        assert np.allclose(epipolar.rotation_log_likelihood(hypotheses, pair, sigma), want, rtol=1e-9, atol=1e-9)
    errors, _ = _matrix_sampson(hypotheses, pair)  # what the refinement and the reported support use
    assert np.allclose(epipolar.hypothesis_errors(hypotheses, pair), errors, rtol=1e-9, atol=1e-20)

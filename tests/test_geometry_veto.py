"""The model's veto on the photos' matches, and the ranking of guided photos (model/two_view/guidance.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("cv2")

from model.two_view.guidance import guide  # noqa: E402
from model.two_view.settings import GeometrySettings  # noqa: E402
from tests.two_view_pairs import small_predictor, synthetic_pair  # noqa: E402


def _confident_outputs():
    """An untrained model's outputs for one set of 2 images, its belief for image 2 all on hypothesis 0."""
    from model.aden import ADen
    from model.config import cpu

    torch.manual_seed(0)
    model = ADen(cpu().model.replace(pretrained_backbone=False, image_size=64, num_hypotheses=50)).eval()
    with torch.no_grad():
        outputs = model(torch.rand(1, 2, 3, 64, 64), torch.zeros(1, 2, 3))
    outputs["pred_logits"][0, 1] = 0.0
    outputs["pred_logits"][0, 1, 0] = 50.0
    return model, outputs


def _turned(rotation: np.ndarray, degrees: float) -> np.ndarray:
    angle = np.radians(degrees)
    about_x = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
    return about_x @ rotation


def test_matches_the_model_believes_guide_and_matches_it_does_not_are_dropped():
    model, outputs = _confident_outputs()
    believed = outputs["pred_rotations"][0, 1, 0].double().numpy()
    veto = GeometrySettings(min_model_mass=0.5, model_radius_deg=30.0)
    near = guide(model, outputs, [[None, synthetic_pair(_turned(believed, 10.0), [0.5, 0, 0.1])]], veto)
    far = guide(model, outputs, [[None, synthetic_pair(_turned(believed, 90.0), [0.5, 0, 0.1])]], veto)
    assert near["geometry_trusted"].tolist() == [[False, True]]  # all the mass is 10 degrees away: kept
    assert far["geometry_trusted"].tolist() == [[False, False]]  # none within 30 degrees of it: the model's answer
    unvetoed = GeometrySettings(min_model_mass=0.0, min_model_ratio=0.0)
    no_veto = guide(model, outputs, [[None, synthetic_pair(_turned(believed, 90.0), [0.5, 0, 0.1])]], unvetoed)
    assert no_veto["geometry_trusted"].tolist() == [[False, True]]  # without the veto the same matches would guide


def test_a_vetoed_photo_gets_exactly_the_answer_without_geometry():
    predictor, sets = small_predictor()
    predictor.geometry_settings = GeometrySettings(
        weight=0.2, min_model_mass=0.0, min_model_ratio=0.0
    )  # an untrained model's belief
    plain = predictor.predict_prepared(sets, top_k=3)
    truth = _turned(np.eye(3), 25.0)
    pairs = [[None, synthetic_pair(truth, [0.5, 0, 0.1])], None]
    guided = predictor.predict_prepared(sets, top_k=3, geometry=pairs)
    assert not torch.equal(guided[0][1].rotations, plain[0][1].rotations)  # the matches move it without a veto
    predictor.geometry_settings = GeometrySettings(min_model_mass=1.01)  # no belief can reach it: always vetoed
    vetoed = predictor.predict_prepared(sets, top_k=3, geometry=pairs)
    assert torch.equal(vetoed[0][1].rotations, plain[0][1].rotations)
    assert torch.allclose(vetoed[0][1].probabilities, plain[0][1].probabilities, atol=1e-6)


def test_guided_photos_can_be_ranked_by_the_predictors_own_ranking():
    from model.inference import guided_ranking
    from model.postprocess import rank_hypotheses
    from model.two_view.guidance import as_evidence

    assert guided_ranking(GeometrySettings(ranking="discriminator")) == "discriminator"
    assert guided_ranking(GeometrySettings(ranking="model")) is None  # None: the predictor's own
    predictor, sets = small_predictor(counts=(2,))
    predictor.ranking, predictor.candidates = "mm", 20
    predictor.geometry_settings = GeometrySettings(
        ranking="model", weight=0.0, refine=False, min_model_mass=0.0, min_model_ratio=0.0
    )
    pair = synthetic_pair(_turned(np.eye(3), 25.0), [0.5, 0, 0.1])
    recorded = {}
    forward = predictor.forward
    predictor.forward = lambda *args: recorded.setdefault("outputs", forward(*args))
    answer = predictor.predict_prepared(sets, top_k=3, geometry=[[None, pair]])[0][1]
    guided = guide(predictor.model, recorded["outputs"], [[None, as_evidence(pair)]], predictor.geometry_settings)
    by_mm = rank_hypotheses(guided, top_k=3, ranking="mm", candidates=20)[0][1]
    by_discriminator = rank_hypotheses(guided, top_k=3)[0][1]
    assert torch.equal(answer.rotations, by_mm.rotations)
    assert not torch.equal(by_mm.rotations, by_discriminator.rotations)  # the two rankings do differ here


def test_the_relative_veto_spares_a_model_that_believes_nothing_in_particular():
    import math

    from model.geometry import geodesic_distance

    model, outputs = _confident_outputs()
    outputs["pred_logits"][0, 1] = 0.0  # a flat belief over 50 scattered hypotheses
    rotations = outputs["pred_rotations"][0, 1].float()
    close = geodesic_distance(rotations[:, None], rotations[None]) < math.radians(30.0)
    densest = rotations[int(close.sum(-1).argmax())].double().numpy()  # the region it believes most, still little
    pair = [[None, synthetic_pair(densest, [0.5, 0, 0.1])]]
    relative = guide(model, outputs, pair, GeometrySettings(min_model_mass=0.0, min_model_ratio=0.5))
    absolute = guide(model, outputs, pair, GeometrySettings(min_model_mass=0.5, min_model_ratio=0.0))
    assert relative["geometry_trusted"].tolist() == [[False, True]]
    assert absolute["geometry_trusted"].tolist() == [[False, False]]  # under half of a flat belief is anywhere
    model, confident = _confident_outputs()  # sure of hypothesis 0: matches 90 degrees away are vetoed
    away = _turned(confident["pred_rotations"][0, 1, 0].double().numpy(), 90.0)
    vetoed = guide(
        model,
        confident,
        [[None, synthetic_pair(away, [0.5, 0, 0.1])]],
        GeometrySettings(min_model_mass=0, min_model_ratio=0.5),
    )
    assert vetoed["geometry_trusted"].tolist() == [[False, False]]

"""The losses: who gets gradient, and values checked against hand-worked numbers."""

import math

import pytest
import torch

from model.aden import ADen
from model.config import LossConfig, tiny
from model.criterion import ADenCriterion, nearest_hypotheses
from model.density import kde_log_density, mixture_log_density
from model.geometry import geodesic_distance, quaternion_to_matrix, random_rotations


def tiny_model_and_batch(views=(3, 2)):
    model = ADen(tiny().model)
    batch_size, n = len(views), max(views)
    size = model.config.image_size
    mask = torch.zeros(batch_size, n, dtype=torch.bool)
    for b, v in enumerate(views):
        mask[b, :v] = True
    batch = {
        "images": torch.randn(batch_size, n, 3, size, size),
        "crop_params": torch.randn(batch_size, n, 3),
        "rotations": random_rotations((batch_size, n)),
        "translations": torch.randn(batch_size, n, 3),
        "mask": mask,
    }
    return model, batch


def generator_gradients(loss_config: LossConfig):
    model, batch = tiny_model_and_batch()
    outputs = model(batch["images"], batch["crop_params"], batch["mask"])
    for key in ("pred_quaternions", "pred_translations"):
        outputs[key].retain_grad()
    criterion = ADenCriterion(loss_config)
    loss = criterion.loss_generator(
        outputs, batch["rotations"], batch["translations"], criterion.image_weights(batch["mask"])
    )
    loss.backward()
    return outputs, batch


def test_only_the_nearest_hypothesis_gets_generator_gradient():
    outputs, batch = generator_gradients(LossConfig(generator_topk=1))
    nearest = geodesic_distance(outputs["pred_rotations"], batch["rotations"].unsqueeze(2)).argmin(-1)  # (B, N)
    for key in ("pred_quaternions", "pred_translations"):
        touched = outputs[key].grad.abs().sum(-1) > 0  # (B, N, M)
        for b, i in batch["mask"].nonzero().tolist():
            assert touched[b, i].nonzero().flatten().tolist() == [nearest[b, i].item()], key
        # Padded image slots receive nothing at all.
        assert not touched[~batch["mask"]].any(), key


@pytest.mark.parametrize(("topk", "expected"), [(3, 3), (None, tiny().model.num_hypotheses)])
def test_topk_and_all_variants_pull_exactly_that_many_hypotheses(topk, expected):
    outputs, batch = generator_gradients(LossConfig(generator_topk=topk))
    touched = outputs["pred_quaternions"].grad.abs().sum(-1) > 0
    counts = touched[batch["mask"]].sum(-1)
    assert (counts == expected).all()


def test_nearest_hypotheses_are_sorted_nearest_first():
    rotations = random_rotations((1, 1, 50))
    gt = random_rotations((1, 1))
    index = nearest_hypotheses(rotations, torch.zeros(1, 1, 50, 3), gt, torch.zeros(1, 1, 3), k=5)
    d = geodesic_distance(rotations, gt.unsqueeze(2))[0, 0]
    assert index[0, 0].tolist() == d.argsort()[:5].tolist()


def test_generator_loss_value_is_geodesic_plus_translation_distance_of_the_nearest():
    # One image, two hypotheses: identity and a 90-degree turn; ground truth 30 degrees from identity.
    c, s = math.cos(math.pi / 12), math.sin(math.pi / 12)  # half of 30 degrees
    quats = torch.tensor([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)]])
    outputs = {
        "pred_rotations": quaternion_to_matrix(quats)[None, None],
        "pred_translations": torch.tensor([[0.0, 0.0, 1.0], [5.0, 5.0, 5.0]])[None, None],
    }
    gt_rotation = quaternion_to_matrix(torch.tensor([0.0, 0.0, s, c]))[None, None]
    gt_translation = torch.tensor([[[0.0, 3.0, 5.0]]])  # 5 away from [0, 0, 1]: a 3-4-5 triangle
    criterion = ADenCriterion(LossConfig())
    loss = criterion.loss_generator(outputs, gt_rotation, gt_translation, torch.ones(1, 1))
    assert loss.item() == pytest.approx(math.pi / 6 + 5.0, abs=1e-5)


class LogitsFromTranslationSum(torch.nn.Module):
    """A stand-in model whose discriminator logit is the sum of a pose's translation: easy to work by hand."""

    def __init__(self):
        super().__init__()
        self.discriminator = lambda features, rotations, translations: translations.sum(-1)

    def score(self, features, hypotheses):
        return hypotheses.translations.sum(-1)


def test_discriminator_nll_equals_the_hand_computed_value():
    # Ground-truth logit 1, negatives 0 and 2: -log(e^1 / (e^1 + e^0 + e^2)) = log(1 + e + e^2) - 1 = 1.40761.
    outputs = {
        "features": torch.zeros(1, 2, 4),
        "pred_quaternions": torch.zeros(1, 2, 2, 4),
        "pred_rotations": torch.eye(3).expand(1, 2, 2, 3, 3),
        "pred_translations": torch.tensor([[[[0.0, 0, 0], [1.0, 1, 0]], [[0.0, 0, 0], [1.0, 1, 0]]]]),
    }
    gt_translations = torch.tensor([[[1.0, 0.0, 0.0], [9.0, 9.0, 9.0]]])
    criterion = ADenCriterion(LossConfig(negatives="clean"))
    weights = torch.tensor([[1.0, 0.0]])  # the second image is padding: its huge logit must not count
    loss = criterion.loss_discriminator(
        LogitsFromTranslationSum(), outputs, torch.eye(3).expand(1, 2, 3, 3), gt_translations, weights
    )
    assert loss.item() == pytest.approx(1.40761, abs=1e-5)


def test_discriminator_loss_never_moves_the_generator_but_trains_the_shared_features():
    model, batch = tiny_model_and_batch()
    outputs = model(batch["images"], batch["crop_params"], batch["mask"])
    criterion = ADenCriterion(LossConfig())
    weights = criterion.image_weights(batch["mask"])
    loss = criterion.loss_discriminator(model, outputs, batch["rotations"], batch["translations"], weights)
    loss.backward()
    assert all(p.grad is None for p in model.generator.parameters())
    assert model.discriminator.score_mlp[0].weight.grad.abs().sum() > 0
    assert model.fusion.input_proj.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("negatives", ["noisy", "clean", "random", "noisy+clean"])
@pytest.mark.parametrize("objective", ["aden", "kde", "mm"])
def test_every_objective_and_negative_kind_gives_a_finite_loss_and_gradients(objective, negatives):
    model, batch = tiny_model_and_batch()
    outputs = model(batch["images"], batch["crop_params"], batch["mask"])
    losses = ADenCriterion(LossConfig(objective=objective, negatives=negatives))(model, outputs, batch)
    losses["loss"].backward()
    assert torch.isfinite(losses["loss"])
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    assert model.generator.queries.weight.grad.abs().sum() > 0


def test_noisy_negatives_differ_from_the_clean_hypotheses_and_grow_with_sigma():
    model, batch = tiny_model_and_batch()
    outputs = model(batch["images"], batch["crop_params"], batch["mask"])
    spreads = []
    for sigma in (0.0, 0.3, 3.0):
        negatives = ADenCriterion(LossConfig(query_noise_std=sigma)).negatives(model, outputs)
        spreads.append(geodesic_distance(negatives.rotations, outputs["pred_rotations"]).mean().item())
    assert spreads[0] < 1e-5 < spreads[1] < spreads[2]


def test_noisy_plus_clean_negatives_hold_the_noisy_set_then_the_clean_hypotheses():
    model, batch = tiny_model_and_batch()
    outputs = model(batch["images"], batch["crop_params"], batch["mask"])
    negatives = ADenCriterion(LossConfig(negatives="noisy+clean")).negatives(model, outputs)
    m = outputs["pred_rotations"].shape[2]
    assert negatives.rotations.shape[2] == 2 * m
    assert torch.equal(negatives.rotations[:, :, m:], outputs["pred_rotations"])
    assert geodesic_distance(negatives.rotations[:, :, :m], outputs["pred_rotations"]).mean() > 1e-3
    assert not negatives.rotations.requires_grad


def test_kde_density_equals_the_hand_computed_value():
    # Two samples at distances 0 and pi/2, h = 0.5, d = 3: p = (1 + e^-pi) / (2 * 0.5^3) = 4.172856.
    distances = torch.tensor([[[0.0, math.pi / 2]]])
    assert kde_log_density(distances, 0.5).item() == pytest.approx(math.log(4.172856), abs=1e-5)


def test_mixture_density_weights_and_scales_enter_as_written():
    # w = (0.25, 0.75), h = (0.5, 1.0), distances (0.5, 1.0): p = 0.25/0.125 e^-1 + 0.75 e^-1 = 2.75 / e.
    distances = torch.tensor([[0.5, 1.0]])
    log_p = mixture_log_density(distances, torch.tensor([0.25, 0.75]).log(), torch.tensor([0.5, 1.0]).log())
    assert log_p.item() == pytest.approx(math.log(2.75) - 1.0, abs=1e-6)


def test_kde_loss_is_lower_when_samples_sit_on_the_ground_truth():
    gt = random_rotations((1, 1))
    near = {"pred_rotations": gt.unsqueeze(2).expand(1, 1, 8, 3, 3)}
    far = {"pred_rotations": random_rotations((1, 1, 8))}
    criterion = ADenCriterion(LossConfig(objective="kde"))
    weights = torch.ones(1, 1)
    assert criterion.loss_kde(near, gt, weights) < criterion.loss_kde(far, gt, weights)


def test_reference_image_can_be_left_out_of_the_losses():
    mask = torch.tensor([[True, True, False]])
    assert ADenCriterion(LossConfig(include_reference_image=False)).image_weights(mask).tolist() == [[0.0, 1.0, 0.0]]


def test_regression_baseline_regresses_every_hypothesis_and_has_no_discriminator_loss():
    model, batch = tiny_model_and_batch()
    outputs = model(batch["images"], batch["crop_params"], batch["mask"])
    outputs["pred_quaternions"].retain_grad()
    losses = ADenCriterion(LossConfig(objective="regression"))(model, outputs, batch)
    assert "loss_discriminator" not in losses
    losses["loss"].backward()
    touched = outputs["pred_quaternions"].grad.abs().sum(-1) > 0
    assert touched[batch["mask"]].all()
    assert all(p.grad is None for p in model.discriminator.parameters())

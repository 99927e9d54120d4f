"""The training shortcuts of issue 16: the same losses and gradients as the plain computation, at less cost."""

import pytest
import torch

from model.aden import ADen, fit_feature_norm
from model.config import LossConfig, tiny
from model.criterion import ADenCriterion, huber
from tests.test_criterion import tiny_model_and_batch


def test_selected_queries_give_the_matching_rows_of_the_full_output():
    model, batch = tiny_model_and_batch()
    features = torch.randn(2, 3, model.config.d_model)
    full = model.generator(features)
    index = torch.randint(model.config.num_hypotheses, (2, 3, 4))
    chosen = model.generator(features, query_index=index)
    expected = full.rotations.gather(2, index[..., None, None].expand(2, 3, 4, 3, 3))
    torch.testing.assert_close(chosen.rotations, expected, atol=1e-5, rtol=1e-5)
    assert chosen.translations.shape == (2, 3, 4, 3)


def test_sparse_generator_loss_has_the_plain_value_and_gradient():
    torch.manual_seed(0)
    model, batch = tiny_model_and_batch()
    criterion = ADenCriterion(LossConfig(smooth_below_deg=5.0, smooth_below_translation=0.05))
    weights = criterion.image_weights(batch["mask"])
    grads, values = [], []
    for sparse in (False, True):
        model.zero_grad()
        outputs = model(batch["images"], batch["crop_params"], batch["mask"], hypotheses_grad=not sparse)
        assert outputs["pred_rotations"].requires_grad is not sparse
        loss = criterion.loss_generator(outputs, batch["rotations"], batch["translations"], weights, model=model)
        loss.backward()
        values.append(loss.detach())
        grads.append({n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None})
    torch.testing.assert_close(values[0], values[1])
    assert grads[0].keys() == grads[1].keys()
    assert grads[0]
    for name in grads[0]:
        torch.testing.assert_close(grads[0][name], grads[1][name], atol=1e-5, rtol=1e-4, msg=name)


def test_whole_aden_step_trains_with_sparse_outputs_and_a_negative_subset():
    model, batch = tiny_model_and_batch()
    criterion = ADenCriterion(LossConfig(num_negatives=8, negatives="noisy+clean"))
    outputs = model(batch["images"], batch["crop_params"], batch["mask"], hypotheses_grad=False)
    negatives = criterion.negatives(model, outputs)
    assert negatives.rotations.shape[:3] == (2, 3, 16)  # 8 noisy + 8 clean
    losses = criterion(model, outputs, batch)
    losses["loss"].backward()
    assert model.generator.queries.weight.grad.abs().sum() > 0
    assert model.discriminator.score_mlp[0].weight.grad.abs().sum() > 0


def test_huber_is_smooth_at_zero_and_a_shifted_distance_above_delta():
    x = torch.tensor([0.0, 0.05, 0.2, 1.0], requires_grad=True)
    y = huber(x, 0.1)
    torch.testing.assert_close(y.detach(), torch.tensor([0.0, 0.0125, 0.15, 0.95]))
    y.sum().backward()
    torch.testing.assert_close(x.grad, torch.tensor([0.0, 0.5, 1.0, 1.0]))
    assert torch.equal(huber(x, 0.0), x)


def test_feature_norm_standardises_and_survives_a_checkpoint(tmp_path):
    from model.checkpoint import load_checkpoint, save_checkpoint

    config = tiny().model.replace(feature_norm=True)
    model = ADen(config)
    features = torch.randn(50, config.feature_dim) * 3 + 7
    fit_feature_norm(model, features)
    torch.testing.assert_close(model.feature_mean, features.mean(0))
    loaded = load_checkpoint(save_checkpoint(tmp_path / "c.safetensors", model))
    torch.testing.assert_close(loaded.feature_std, model.feature_std)
    with pytest.raises(ValueError, match="feature_norm"):
        fit_feature_norm(ADen(tiny().model), features)


def test_reference_concat_gives_each_token_image_1s_and_keeps_padding_out():
    from tests.test_padding import pad, random_set

    config = tiny().model.replace(reference_concat=True)
    model = ADen(config).eval()
    assert model.fusion.input_proj.in_features == 2 * (config.feature_dim + config.crop_encoding_dim)
    small, large = random_set(2, config.image_size, 1), random_set(4, config.image_size, 2)
    with torch.no_grad():
        batched = model(*pad([small, large], 4))
        alone = model(small[0][None], small[1][None])
    torch.testing.assert_close(batched["pred_logits"][0, :2], alone["pred_logits"][0], atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="reference_concat"):
        tiny().model.replace(reference_concat=True, pooling="patches", backbone="mobilenet_v2")


def test_near_negatives_lie_at_the_drawn_angles_from_the_truth():
    from model.geometry import geodesic_distance, perturbed_rotations, random_rotations

    truth = random_rotations((2, 3))
    turned = perturbed_rotations(truth, 5.0, 45.0, 50)
    angles = geodesic_distance(turned, truth.unsqueeze(2)).rad2deg()
    assert turned.shape == (2, 3, 50, 3, 3)
    assert angles.min() >= 5.0 - 1e-3
    assert angles.max() <= 45.0 + 1e-3
    criterion = ADenCriterion(LossConfig(near_negatives=7))
    model, batch = tiny_model_and_batch()
    outputs = model(batch["images"], batch["crop_params"], batch["mask"], hypotheses_grad=False)
    assert torch.isfinite(criterion(model, outputs, batch)["loss_discriminator"])


def test_negatives_near_the_truth_leave_the_softmax():
    from model.generator import Hypotheses
    from model.geometry import matrix_to_quaternion

    model, batch = tiny_model_and_batch()
    outputs = model(batch["images"], batch["crop_params"], batch["mask"], hypotheses_grad=False)
    # Every generated hypothesis replaced by the truth itself: with the exclusion, only the truth is left.
    truth = batch["rotations"].unsqueeze(2).expand(*outputs["pred_rotations"].shape).contiguous()
    outputs = {**outputs, "pred_rotations": truth, "pred_quaternions": matrix_to_quaternion(truth)}
    weights = torch.ones(batch["mask"].shape)
    plain = ADenCriterion(LossConfig(negatives="clean"))
    excluding = ADenCriterion(LossConfig(negatives="clean", negative_exclusion_deg=10.0))
    args = (model, outputs, batch["rotations"], batch["translations"], weights)
    assert plain.loss_discriminator(*args) > 0.1
    assert excluding.loss_discriminator(*args).abs() < 1e-6
    assert isinstance(plain.negatives(model, outputs), Hypotheses)

"""Patch-token fusion (ModelConfig.pooling = "patches"): shapes, padding, and the paths that run it."""

import torch

from model.aden import ADen
from model.config import cpu
from tests.test_padding import pad, random_set


def patch_config():
    # 64 px: a 2 x 2 map, 4 patch tokens per image. ImageNet weights: a randomly initialised MobileNetV2 maps every
    # image to ~1e-10, which would hide whether the fusion reads the images at all.
    return cpu().model.replace(pooling="patches", image_size=64, depth=1, feature_norm=True)


def test_backbone_keeps_one_token_per_map_position():
    model = ADen(patch_config()).eval()
    with torch.no_grad():
        tokens = model.backbone(torch.randn(3, 3, 64, 64))
    assert tokens.shape == (3, 4, 1280)


def test_padding_changes_no_real_image_output():
    config = patch_config()
    model = ADen(config).eval()
    small, large = random_set(2, config.image_size, 1), random_set(5, config.image_size, 2)
    with torch.no_grad():
        batched = model(*pad([small, large], 5))
        alone = [model(im[None], cp[None]) for im, cp in (small, large)]
    for b, (outputs, views) in enumerate(zip(alone, (2, 5), strict=True)):
        for key in ("pred_rotations", "pred_logits", "features"):
            torch.testing.assert_close(batched[key][b, :views], outputs[key][0], atol=1e-4, rtol=1e-4, msg=key)


def test_the_fusion_compares_views_an_image_output_depends_on_the_other_images():
    config = patch_config()
    model = ADen(config).eval()
    images, crops = random_set(3, config.image_size, 3)
    other = images.clone()
    other[2] = torch.randn_like(other[2])
    with torch.no_grad():
        first = model(images[None], crops[None])["features"][0, 1]
        second = model(other[None], crops[None])["features"][0, 1]
    assert not torch.allclose(first, second, atol=1e-4)


def test_training_step_reaches_every_part_of_the_patch_fusion():
    from model.config import LossConfig
    from model.criterion import ADenCriterion
    from model.geometry import random_rotations

    config = patch_config()
    model = ADen(config)
    images, crops = random_set(3, config.image_size, 4)
    mask = torch.ones(1, 3, dtype=torch.bool)
    batch = {"rotations": random_rotations((1, 3)), "translations": torch.randn(1, 3, 3), "mask": mask}
    outputs = model(images[None], crops[None], mask, hypotheses_grad=False)
    ADenCriterion(LossConfig(num_negatives=16))(model, outputs, batch)["loss"].backward()
    parameters = dict(model.fusion.named_parameters())
    for name in ("input_proj.weight", "position", "camera_token", "crop_proj.weight", "reference_encoding"):
        assert parameters[name].grad.abs().sum() > 0, name


def test_feature_norm_statistics_come_from_every_patch():
    from model.aden import fit_feature_norm

    model = ADen(patch_config())
    patches = torch.randn(6, 4, 1280) * 2 + 5
    fit_feature_norm(model, patches)
    torch.testing.assert_close(model.feature_mean, patches.reshape(-1, 1280).mean(0))

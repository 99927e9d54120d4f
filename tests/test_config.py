"""Presets are what the paper and the design say, and bad settings fail early with a fix in the message."""

import pytest

from model.config import LossConfig, ModelConfig, get_preset


def test_paper_preset_matches_the_paper():
    preset = get_preset("paper")
    assert preset.model.backbone == "resnet50_aa"
    assert preset.model.feature_dim == 2048
    assert preset.model.depth == 6
    assert preset.model.num_hypotheses == 500
    assert preset.model.query_dim == 256
    assert preset.loss.query_noise_std == 3.0
    assert preset.loss.generator_topk == 1
    assert preset.loss.negatives == "noisy"
    assert preset.loss.kde_bandwidth == 0.13


def test_cpu_preset_uses_the_imagenet_mobilenet():
    model = get_preset("cpu").model
    assert model.backbone == "mobilenet_v2"
    assert model.pretrained_backbone
    assert model.crop_encoding_dim == 48  # RelPose++'s 3 numbers x sin/cos x 8 frequencies
    assert model.pooling == "mean"
    assert model.feature_dim == 1280
    assert model.replace(pooling="spatial").feature_dim == 64 * 5 * 5  # 160 px -> a 5 x 5 map at stride 32


@pytest.mark.parametrize(("size", "side"), [(160, 5), (224, 7), (100, 4), (33, 2)])
def test_feature_map_side_rounds_up_at_each_stride_2_stage(size, side):
    assert ModelConfig(image_size=size).feature_map_side == side


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"backbone": "vgg"}, "unknown; choose one of"),
        ({"d_model": 100, "heads": 8}, "divisible"),
        ({"num_hypotheses": 0}, "num_hypotheses"),
        ({"image_size": 8}, "too small"),
        ({"pooling": "max"}, "pooling"),
        ({"backbone": "resnet50_aa", "pooling": "spatial"}, "mobilenet_v2 only"),
        ({"pooling": "spatial", "spatial_channels": 0}, "spatial_channels"),
    ],
)
def test_bad_model_settings_are_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        ModelConfig(**changes)


@pytest.mark.parametrize("field", ["generator_topk", "query_noise_std", "kde_bandwidth"])
def test_bad_loss_settings_are_refused(field):
    bad = {"generator_topk": 0, "query_noise_std": -1.0, "kde_bandwidth": 0.0}
    with pytest.raises(ValueError, match=field):
        LossConfig(**{field: bad[field]})


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(ValueError, match="cpu"):
        get_preset("huge")

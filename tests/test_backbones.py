"""Backbones: the shipped ImageNet weights are live, and the paper's ResNet-50 is what it says."""

import pytest
import torch
from PIL import Image
from skimage import data as skdata

from model.aden import ADen
from model.backbones import MobileNetV2Backbone, build_backbone, load_matching_weights, read_state_dict
from model.backbones.mobilenet_v2 import MobileNetV2, shipped_weights_path
from model.backbones.resnet_aa import AntiAliasedResNet50, BlurPool
from model.config import cpu, paper
from model.preprocess import centre_square_box, crop_and_resize

IMAGENET_CATS = range(281, 286)  # tabby, tiger cat, Persian, Siamese, Egyptian cat


def test_shipped_mobilenet_weights_load_with_no_missing_or_unexpected_keys():
    net = MobileNetV2()
    result = net.load_state_dict(read_state_dict(shipped_weights_path()), strict=False)
    assert result.missing_keys == []
    assert result.unexpected_keys == []


def test_shipped_mobilenet_weights_classify_the_chelsea_photo_as_a_cat():
    net = MobileNetV2()
    net.load_state_dict(read_state_dict(shipped_weights_path()))
    net.eval()
    photo = Image.fromarray(skdata.chelsea())
    image = crop_and_resize(photo, centre_square_box(*photo.size), 224)
    with torch.no_grad():
        probabilities = net(image[None]).softmax(-1)[0]
    top = probabilities.argmax().item()
    assert top in IMAGENET_CATS, top
    assert probabilities[list(IMAGENET_CATS)].sum() > 0.5


def test_cpu_preset_backbone_is_the_pretrained_one_with_frozen_norm_statistics():
    backbone = MobileNetV2Backbone(cpu().model)
    reference = read_state_dict(shipped_weights_path())
    assert torch.equal(backbone.net.features[0][0].weight, reference["features.0.0.weight"])
    before = backbone.net.features[1].conv[0][1].running_mean.clone()
    backbone.train()
    backbone(torch.randn(4, 3, 64, 64))
    assert torch.equal(backbone.net.features[1].conv[0][1].running_mean, before)
    assert backbone.net.features[1].conv[0][1].weight.requires_grad


def test_spatial_pooling_keeps_the_map_whole_and_resumes_from_any_cached_stem():
    config = cpu().model.replace(pooling="spatial")
    backbone = MobileNetV2Backbone(config).eval()
    images = torch.randn(2, 3, config.image_size, config.image_size)
    with torch.no_grad():
        features = backbone(images)
        assert features.shape == (2, config.feature_dim)
        # Frozen-stem training starts after the whole convolutional trunk (18 blocks) or anywhere before it.
        for blocks in (14, 18):
            assert torch.allclose(backbone(backbone.stem(images, blocks), blocks), features, atol=1e-5)
        map_ = backbone.pool(backbone.stem(images, 18))
        assert torch.equal(features, map_.flatten(1))


def test_spatial_pooling_tells_a_photo_from_its_mirror_image_where_mean_pooling_barely_does():
    # ImageNet training flips its photos, so its average-pooled features hardly change under a mirror flip;
    # a view from the left and one from the right would look alike. The flattened map keeps the layout.
    photo = Image.fromarray(skdata.chelsea())
    image = crop_and_resize(photo, centre_square_box(*photo.size), 160)[None]
    mirrored = image.flip(-1)
    torch.manual_seed(0)
    spatial = MobileNetV2Backbone(cpu().model.replace(pooling="spatial")).eval()
    mean = MobileNetV2Backbone(cpu().model).eval()

    def change(backbone):
        with torch.no_grad():
            a, b = backbone(image)[0], backbone(mirrored)[0]
        return float((a - b).norm() / a.norm())

    assert change(mean) < 0.3  # measured 0.22 (and 0.45 for the spatial features)
    assert change(spatial) > 1.5 * change(mean)


def test_paper_backbone_is_antialiased_resnet50_with_groupnorm():
    net = build_backbone(paper().model)
    assert isinstance(net, AntiAliasedResNet50)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
    assert sum(isinstance(m, torch.nn.GroupNorm) for m in net.modules()) == 53
    # One BlurPool for the stem and two (main path and shortcut) for each of the 3 strided stages.
    assert sum(isinstance(m, BlurPool) for m in net.modules()) == 7
    assert 23.4e6 < sum(p.numel() for p in net.parameters()) < 23.6e6  # ResNet-50 without its classifier
    with torch.no_grad():
        assert net(torch.randn(1, 3, 224, 224)).shape == (1, 2048)


def test_blurpool_is_a_normalised_low_pass_filter():
    blur = BlurPool(2)
    constant = torch.full((1, 2, 8, 8), 3.0)
    assert torch.allclose(blur(constant), torch.full((1, 2, 4, 4), 3.0))
    checkerboard = (torch.arange(8)[:, None] + torch.arange(8)[None, :]) % 2
    assert blur(checkerboard.float().expand(1, 2, 8, 8)).std() < 0.05


def test_paper_backbone_loads_weights_from_a_local_file(tmp_path):
    source = AntiAliasedResNet50()
    state = dict(source.state_dict())
    state["fc.weight"] = torch.zeros(1000, 2048)  # an ImageNet checkpoint also carries its classifier
    path = tmp_path / "resnet50.pth"
    torch.save(state, path)
    net = build_backbone(paper().model.replace(backbone_weights=str(path)))
    assert torch.equal(net.layer3[2].conv2.weight, source.layer3[2].conv2.weight)


def test_paper_backbone_refuses_weights_of_another_architecture(tmp_path):
    path = tmp_path / "mobilenet.pth"
    torch.save(MobileNetV2().state_dict(), path)
    with pytest.raises(ValueError, match="do not fit"):
        load_matching_weights(AntiAliasedResNet50(), read_state_dict(path))


def test_missing_weights_file_says_which_path():
    with pytest.raises(FileNotFoundError, match="nowhere.pth"):
        read_state_dict("/nowhere.pth")


def test_the_pca_block_projects_the_final_map_and_flatten_keeps_its_layout():
    from model.backbones import fit_pca_projection, pca_basis
    from model.config import ModelConfig

    torch.manual_seed(0)
    plain = ADen(ModelConfig(pretrained_backbone=False, image_size=64)).backbone.eval()
    config = ModelConfig(pretrained_backbone=False, image_size=64, pca_channels=8, pooling="flatten")
    projected = ADen(config).backbone.eval()
    projected.net.load_state_dict(plain.net.state_dict(), strict=False)  # the same 19 blocks; block 19 is new
    images = torch.rand(3, 3, 64, 64)
    with torch.no_grad():
        maps = plain.stem(images, 19)  # (3, 1280, 2, 2)
        patches = maps.permute(0, 2, 3, 1).reshape(-1, maps.shape[1])
        mean, basis = pca_basis(patches, 8)
        fit_pca_projection(projected, mean, basis)
        expected = ((maps.permute(0, 2, 3, 1) - mean) @ basis).permute(0, 3, 1, 2)
        assert torch.allclose(projected.stem(images, 20), expected, atol=1e-4)
        tokens = projected(images)
    assert tokens.shape == (3, config.feature_dim) == (3, 8 * 2 * 2)
    assert torch.allclose(tokens, expected.flatten(1), atol=1e-4)  # flattened, not pooled: left and right differ

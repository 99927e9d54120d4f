"""ModelConfig.matcher_features (issue 29, item 4): XFeat's frozen map joins each image's vector, the same numbers
from the crops (serving) as from a cache of its maps (frozen-stem training), grown from a checkpoint without it
exactly, and left to its wheel by a trained checkpoint."""

from __future__ import annotations

import pytest
import roma
import torch

from model.aden import ADen
from model.config import cpu
from model.training.feature_cache import StemCache
from model.training.grow import grown_state
from model.training.sources import CachedStemSource

SIZE, GRID = 64, 4  # XFeat needs a multiple of 32; its 1/8 map (8 x 8) pools evenly to the 4 x 4 grid


def config(matcher: str | None = "xfeat", pretrained: bool = False):
    return cpu().model.replace(
        image_size=SIZE,
        num_hypotheses=8,
        pooling="spatial",
        feature_norm=True,
        reference_concat=True,
        pretrained_backbone=pretrained,
        matcher_features=matcher,
        matcher_grid=GRID,
    )


def test_the_matchers_map_widens_each_images_vector_and_bad_settings_are_refused():
    plain, with_matcher = config(None), config()
    assert with_matcher.feature_dim == plain.feature_dim + 64 * GRID * GRID
    assert with_matcher.backbone_dim == plain.feature_dim
    with pytest.raises(ValueError, match="multiple of 32"):
        config().replace(image_size=80)
    with pytest.raises(ValueError, match="pools evenly"):
        config().replace(matcher_grid=5)
    with pytest.raises(ValueError, match="patches"):
        config().replace(pooling="patches", reference_concat=False)
    with pytest.raises(ValueError, match="unknown"):
        config().replace(matcher_features="sift")


def test_cached_matcher_maps_give_the_features_the_crops_give():
    torch.manual_seed(0)
    model = ADen(config()).eval()
    crops = torch.randn(3, 3, SIZE, SIZE)
    with torch.no_grad():
        whole = model.backbone(crops)
        assert whole.shape == (3, model.config.feature_dim)
        stem, maps = model.backbone.stem(crops, 14), model.backbone.matcher(crops)
        assert torch.allclose(model.backbone(stem, 14, maps), whole, atol=1e-6)
        with pytest.raises(ValueError, match="cached matcher_maps"):
            model.backbone(stem, 14)
    model.train()  # the matcher keeps its statistics while the rest trains
    assert not model.backbone.matcher.training
    assert not any(p.requires_grad for p in model.backbone.matcher.parameters())


def test_a_grown_model_computes_what_its_checkpoint_did_until_its_new_columns_move():
    torch.manual_seed(0)
    initial = ADen(config(None)).eval()
    with torch.no_grad():
        initial.feature_mean.uniform_(-1, 1)
        initial.feature_std.uniform_(0.5, 2)
    grown = ADen(config())
    grown.load_state_dict(grown_state(initial, grown))
    grown.eval()
    images, crops = torch.randn(2, 3, 3, SIZE, SIZE), torch.randn(2, 3, 3)
    with torch.no_grad():
        before, after = initial(images, crops), grown(images, crops)
        assert torch.allclose(before["pred_logits"], after["pred_logits"], atol=1e-5)
        assert torch.allclose(before["pred_rotations"], after["pred_rotations"], atol=1e-5)
        assert torch.allclose(before["features"], after["features"], atol=1e-5)
        grown.fusion.input_proj.weight[:, initial.config.feature_dim :].normal_()  # the matcher's columns move
        assert not torch.allclose(before["features"], grown(images, crops)["features"], atol=1e-2)
    with pytest.raises(ValueError, match="more than the matcher"):
        grown_state(ADen(config(None).replace(depth=2)), ADen(config()))


def _cache(maps: torch.Tensor, crops: torch.Tensor, names=("a", "b")) -> StemCache:
    frames = maps.shape[1]
    torch.manual_seed(1)  # cameras 2 units from the origin, looking at it (world-to-camera R, T = (0, 0, 2))
    rotations, translations = roma.random_rotmat(frames).double(), torch.tensor([0.0, 0.0, 2.0]).repeat(frames, 1)
    return StemCache(
        maps, crops, rotations, translations.double(),
        [(0, frames // 2), (frames // 2, frames)], list(names), ["c", "c"], 14, SIZE,
    )  # fmt: skip


def test_batches_carry_the_matcher_maps_of_their_own_frames_and_other_crops_are_refused():
    frames = 8
    crops = torch.randn(1, frames, 3)
    stems = torch.arange(frames, dtype=torch.float16).view(1, frames, 1, 1, 1).expand(1, frames, 2, 2, 2)
    matcher = torch.arange(frames, dtype=torch.float16).view(1, frames, 1, 1, 1).expand(1, frames, 4, GRID, GRID) + 100
    source = CachedStemSource(_cache(stems.clone(), crops), 2, (3, 3), 0, matcher=_cache(matcher.clone(), crops))
    batch = source.sample(3)
    assert batch["matcher_maps"].shape == (2, 3, 4, GRID, GRID)
    assert torch.equal(batch["matcher_maps"][..., 0, 0, 0], batch["images"][..., 0, 0, 0] + 100)
    with pytest.raises(ValueError, match="other crops"):
        CachedStemSource(_cache(stems, crops), 2, (3, 3), 0, matcher=_cache(matcher, crops + 1))


def test_a_trained_checkpoint_leaves_the_matcher_to_its_wheel(tmp_path):
    from safetensors.torch import load_file

    from model.checkpoint import load_checkpoint, save_trained_checkpoint

    torch.manual_seed(0)
    model = ADen(config(pretrained=True)).eval()
    path = save_trained_checkpoint(tmp_path / "m.safetensors", model, 14)
    assert not any(key.startswith("backbone.matcher.") for key in load_file(str(path)))
    loaded = load_checkpoint(path)
    images, crops = torch.randn(1, 3, 3, SIZE, SIZE), torch.randn(1, 3, 3)
    with torch.no_grad():
        assert torch.equal(model(images, crops)["pred_logits"], loaded(images, crops)["pred_logits"])


# The ONNX export of sets of 2..10 takes ~20 s: slow.
@pytest.mark.parametrize("runtime", ["torch", pytest.param("onnxruntime", marks=pytest.mark.slow)])
def test_the_served_forward_folds_the_matchers_norms_and_exports_exactly(runtime):
    from model.inference import PosePredictor

    torch.manual_seed(0)
    model = ADen(config()).eval()
    images, crops = torch.randn(1, 4, 3, SIZE, SIZE), torch.randn(1, 4, 3)
    with torch.no_grad():
        expected = model(images, crops)["pred_logits"]
    predictor = PosePredictor(model, fold_norms=True, channels_last=runtime == "torch", runtime=runtime)
    with torch.inference_mode():
        served = predictor.forward(images, crops)["pred_logits"]
    assert torch.allclose(served, expected, atol=1e-4)

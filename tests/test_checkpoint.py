"""Checkpoints round-trip exactly, carry their config (and a calibrated temperature), and fail clearly when broken."""

import json

import pytest
import torch
from safetensors.torch import load_file

from model.aden import ADen
from model.checkpoint import (
    RankingChoice,
    load_checkpoint,
    read_metadata,
    read_ranking,
    read_temperature,
    save_checkpoint,
    write_calibrated,
    write_ranking,
)
from model.config import ModelConfig, tiny
from model.inference import PosePredictor


def test_save_and_load_give_the_same_predictions(tmp_path):
    model = ADen(tiny().model).eval()
    path = save_checkpoint(tmp_path / "m.safetensors", model, {"recipe": "unit test"})
    loaded = load_checkpoint(path)
    assert loaded.config == model.config
    assert read_metadata(path)["recipe"] == "unit test"
    images, crops = torch.randn(1, 3, 3, 32, 32), torch.randn(1, 3, 3)
    with torch.no_grad():
        a, b = model(images, crops), loaded(images, crops)
    assert torch.equal(a["pred_logits"], b["pred_logits"])
    assert torch.equal(a["pred_rotations"], b["pred_rotations"])


def test_corrupt_and_foreign_files_are_refused_with_a_clear_error(tmp_path):
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"\x00" * 64)
    with pytest.raises(ValueError, match="not a readable safetensors"):
        load_checkpoint(corrupt)
    from safetensors.torch import save_file

    foreign = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(2)}, str(foreign))
    with pytest.raises(ValueError, match="format"):
        load_checkpoint(foreign)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.safetensors")


def test_config_from_a_newer_version_is_refused():
    with pytest.raises(ValueError, match="unknown ModelConfig fields"):
        ModelConfig.from_dict({**tiny().model.to_dict(), "warp_drive": True})


def test_the_temperature_round_trips_beside_unchanged_weights(tmp_path):
    model = ADen(tiny().model).eval()
    source = save_checkpoint(tmp_path / "raw.safetensors", model, {"recipe": "unit test"})
    assert read_temperature(source) == 1.0  # never calibrated: the raw softmax
    out = write_calibrated(source, tmp_path / "calibrated.safetensors", 2.75, {"split": "val", "images": 12})
    assert read_temperature(out) == 2.75
    meta = read_metadata(out)
    assert meta["recipe"] == "unit test"
    assert json.loads(meta["calibration"]) == {"images": 12, "split": "val"}
    before, after = load_file(str(source)), load_file(str(out))
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert PosePredictor.from_checkpoint(out).temperature == 2.75
    write_calibrated(out, out, 0.5, {})  # in place
    assert read_temperature(out) == 0.5
    assert not list(tmp_path.glob("*.partial"))
    with pytest.raises(ValueError, match="finite number > 0"):
        write_calibrated(source, out, -1.0, {})


@pytest.mark.parametrize("stored", ["0", "-2", "nan", "warm"])
def test_a_bad_stored_temperature_is_refused(tmp_path, stored):
    path = save_checkpoint(tmp_path / "bad.safetensors", ADen(tiny().model), {"temperature": stored})
    with pytest.raises(ValueError, match="temperature"):
        PosePredictor.from_checkpoint(path)


def test_a_stored_ranking_round_trips_and_the_predictor_ranks_by_it(tmp_path):
    raw = save_checkpoint(tmp_path / "raw.safetensors", ADen(tiny().model))
    source = write_calibrated(raw, tmp_path / "t.safetensors", 2.0, {})
    assert read_ranking(source) is None
    assert PosePredictor.from_checkpoint(source).ranking == "discriminator"
    out = write_ranking(source, tmp_path / "mm.safetensors", RankingChoice("mm", 50))
    assert read_ranking(out) == RankingChoice("mm", 50)
    predictor = PosePredictor.from_checkpoint(out)
    assert (predictor.ranking, predictor.candidates, predictor.temperature) == ("mm", 50, 2.0)
    with pytest.raises(ValueError, match="one of"):
        write_ranking(source, out, RankingChoice("discriminator", None))
    with pytest.raises(ValueError, match="candidates"):
        write_ranking(source, out, RankingChoice("mm", 0))


@pytest.mark.parametrize("stored", ['{"candidates": 5}', '{"ranking": "mm", "candidates": -1}', "mm"])
def test_a_bad_stored_ranking_is_refused(tmp_path, stored):
    path = save_checkpoint(tmp_path / "bad.safetensors", ADen(tiny().model), {"ranking": stored})
    with pytest.raises(ValueError, match="ranking"):
        PosePredictor.from_checkpoint(path)


def imagenet_model() -> ADen:
    from model.config import cpu

    torch.manual_seed(0)
    return ADen(cpu().model.replace(image_size=64, num_hypotheses=8, pooling="spatial")).eval()


def test_a_checkpoint_without_its_frozen_stem_loads_it_from_the_weights_wheel(tmp_path):
    from model.checkpoint import FROZEN_STEM_KEY, save_trained_checkpoint

    model = imagenet_model()
    with torch.no_grad():
        model.backbone.net.features[15].conv[0][0].weight.mul_(1.5)  # a trained block after the stem
    path = save_trained_checkpoint(tmp_path / "m.safetensors", model, 14, {"phase": "warmup"})
    stored = load_file(str(path))
    assert not any(k.startswith("backbone.net.features.13.") for k in stored)
    assert "backbone.net.features.15.conv.0.0.weight" in stored
    assert read_metadata(path)[FROZEN_STEM_KEY] == "14"
    loaded = load_checkpoint(path)
    images, crops = torch.randn(1, 3, 3, 64, 64), torch.randn(1, 3, 3)
    with torch.no_grad():
        assert torch.equal(model(images, crops)["pred_logits"], loaded(images, crops)["pred_logits"])


def test_a_trained_stem_is_never_left_out_and_a_missing_trained_tensor_is_refused(tmp_path):
    from safetensors.torch import save_file

    from model.checkpoint import save_trained_checkpoint

    model = imagenet_model()
    with torch.no_grad():
        model.backbone.net.features[3].conv[0][0].weight.add_(0.1)
    with pytest.raises(ValueError, match="not ImageNet's"):
        save_trained_checkpoint(tmp_path / "m.safetensors", model, 14)
    path = save_trained_checkpoint(tmp_path / "m.safetensors", imagenet_model(), 14)
    tensors = load_file(str(path))
    del tensors["generator.queries.weight"]
    save_file(tensors, str(path), metadata=read_metadata(path))
    with pytest.raises(ValueError, match="1 tensors missing"):
        load_checkpoint(path)


def test_a_density_ranking_refuses_outputs_that_lost_the_models_predicted_scales():
    model = ADen(tiny().model.replace(predict_mixture_scale=True)).eval()
    predictor = PosePredictor(model, ranking="mm", candidates=4)
    images, crops = torch.randn(1, 3, 3, 32, 32), torch.randn(1, 3, 3)
    with torch.no_grad():
        outputs = model(images, crops)
    mask = torch.ones(1, 3, dtype=torch.bool)
    assert len(predictor.rank(outputs, mask, 2)[0]) == 3  # the scales are there: ranked
    del outputs["pred_log_scales"]  # as the ONNX graph returns them
    with pytest.raises(ValueError, match="predicted scales"):
        predictor.rank(outputs, mask, 2)

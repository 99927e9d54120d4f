"""Checkpoints round-trip exactly, carry their config, and fail clearly when broken."""

import pytest
import torch

from model.aden import ADen
from model.checkpoint import load_checkpoint, read_metadata, save_checkpoint
from model.config import ModelConfig, tiny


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

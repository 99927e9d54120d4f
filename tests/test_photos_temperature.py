"""The photos-only temperature: its record beside the checkpoint, and the predictor applying it set by set."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import torch

from model.aden import ADen
from model.checkpoint import save_checkpoint, write_calibrated
from model.config import tiny
from model.inference import PosePredictor
from model.photos_temperature import read_photos_temperature, record_path, write_photos_temperature


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    path = save_checkpoint(tmp_path_factory.mktemp("weights") / "tiny.safetensors", ADen(tiny().model))
    return write_calibrated(path, path, 3.0, {"test": "mask boxes"})


def test_the_record_is_read_back_for_its_checkpoint_only(checkpoint, tmp_path, caplog):
    written = write_photos_temperature(checkpoint, 7.5, {"boxes": "none"})
    assert written == record_path(checkpoint) == checkpoint.with_name("tiny.photos.json")
    assert read_photos_temperature(checkpoint) == 7.5
    other = write_calibrated(checkpoint, tmp_path / "tiny.safetensors", 4.0, {"test": "another fit"})
    (tmp_path / "tiny.photos.json").write_text(written.read_text())  # the record of the first file
    with caplog.at_level(logging.WARNING):
        assert read_photos_temperature(other) is None
    assert "another checkpoint" in caplog.text
    assert read_photos_temperature(tmp_path / "absent.safetensors") is None


def test_a_broken_record_is_an_error_that_names_it(tmp_path, checkpoint):
    copy = write_calibrated(checkpoint, tmp_path / "copy.safetensors", 3.0, {"test": "copy"})
    record_path(copy).write_text(json.dumps({"format": "aden-photos-temperature/1", "temperature": 2.0}))
    with pytest.raises(ValueError, match="copy.photos.json"):
        read_photos_temperature(copy)
    with pytest.raises(ValueError, match="temperature"):
        write_photos_temperature(copy, float("nan"), {})


def test_sets_sent_without_boxes_are_tempered_by_the_photos_temperature(checkpoint):
    write_photos_temperature(checkpoint, 7.5, {"boxes": "none"})
    predictor = PosePredictor.from_checkpoint(checkpoint)
    assert (predictor.temperature, predictor.photos_temperature) == (3.0, 7.5)
    size = predictor.config.image_size
    torch.manual_seed(1)
    sets = [(torch.rand(3, 3, size, size), torch.tensor([[0.1, 0.0, 1.2]] * 3)) for _ in range(2)]
    mixed = predictor.predict_prepared(sets, top_k=4, photos_only=[True, False])
    both = predictor.predict_prepared(sets, top_k=4, photos_only=[True, True])
    neither = predictor.predict_prepared(sets, top_k=4)
    for got, expected in ((mixed[0], both[0]), (mixed[1], neither[1])):
        for a, b in zip(got[1:], expected[1:], strict=True):
            assert torch.allclose(a.probabilities, b.probabilities, atol=1e-6)
    # The same logits at 7.5 instead of 3: flatter, each log-ratio to the top scaled by 3 / 7.5.
    p_photos, p_boxes = both[0][1].probabilities.numpy(), neither[0][1].probabilities.numpy()
    assert np.allclose(np.log(p_photos / p_photos[0]), np.log(p_boxes / p_boxes[0]) * 3.0 / 7.5, atol=1e-4)
    with pytest.raises(ValueError, match="photos_only"):
        predictor.predict_prepared(sets, top_k=4, photos_only=[True])

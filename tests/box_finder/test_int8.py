"""The finder's int8 graph: served where it was made from the weights beside it, never from other weights."""

import shutil

import numpy as np
import pytest
from PIL import Image

from model.box_finder.quantize import int8_path
from model.box_finder.runtime import BoxFinder, thumbnail
from model.checkpoint import SHIPPED_FINDER
from perf.photos import jpeg_views


def _probabilities(finder: BoxFinder, photos: list[np.ndarray]) -> np.ndarray:
    return 1 / (1 + np.exp(-np.concatenate([finder.logits(p) for p in photos])))


@pytest.fixture(scope="module")
def thumbnails() -> list[np.ndarray]:
    import io

    return [thumbnail(Image.open(io.BytesIO(data)).convert("RGB")) for data in jpeg_views(4)]


def test_the_shipped_int8_graph_is_served_and_agrees_with_fp32(thumbnails):
    int8, fp32 = BoxFinder(precision="auto"), BoxFinder(precision="fp32")
    assert (int8.precision, fp32.precision) == ("int8", "fp32")
    assert int8.describe()["precision"] == "int8"
    difference = np.abs(_probabilities(int8, thumbnails) - _probabilities(fp32, thumbnails))
    assert difference.mean() < 0.02, difference.mean()


def test_an_int8_graph_of_other_weights_is_not_served(tmp_path, caplog):
    weights = tmp_path / "box_finder.safetensors"
    shutil.copy(SHIPPED_FINDER, weights)
    shutil.copy(int8_path(SHIPPED_FINDER), int8_path(weights))
    assert BoxFinder(weights).precision == "int8"  # the same bytes: its digest matches
    other = tmp_path / "other.safetensors"
    shutil.copy(SHIPPED_FINDER, other)
    from safetensors.torch import load_file, save_file

    tensors = load_file(str(other))
    name = next(iter(tensors))
    tensors[name] = tensors[name] + 1e-3  # other weights, under the int8 graph of the shipped ones
    save_file(tensors, str(other), metadata={"threshold": "0.4"})
    shutil.copy(int8_path(SHIPPED_FINDER), int8_path(other))
    assert BoxFinder(other).precision == "fp32"
    assert "made from other weights" in caplog.text


def test_int8_insisted_on_without_its_graph_says_how_to_make_it(tmp_path):
    weights = tmp_path / "box_finder.safetensors"
    shutil.copy(SHIPPED_FINDER, weights)
    with pytest.raises(FileNotFoundError, match="aden box-finder quantize"):
        BoxFinder(weights, precision="int8")
    assert BoxFinder(weights).precision == "fp32"

"""The box finder's pieces that need no trained weights: locating a box in a map, the crop around it, jitter."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from PIL import Image

from model.box_finder.augment import _warp, augment
from model.box_finder.locate import FoundBox, box_from_logits, box_iou
from model.box_finder.network import INPUT_SIZE, STRIDE
from model.photo_crop import load_upright
from model.preprocess import jitter_box, square_box

CELLS = INPUT_SIZE // STRIDE


def _logits(pieces: list[tuple[int, int, int, int, float]]) -> np.ndarray:
    """A map of -10 with each (row0, col0, row1, col1, logit) rectangle of cells set to its logit."""
    logits = np.full((CELLS, CELLS), -10.0, dtype=np.float32)
    for r0, c0, r1, c1, value in pieces:
        logits[r0:r1, c0:c1] = value
    return logits


def test_the_piece_with_the_most_mass_is_the_object_scaled_to_the_photo():
    # A large confident piece (8 x 6 cells) and a small one (2 x 2): the large one, in a 480 x 240 photo.
    found = box_from_logits(_logits([(4, 6, 10, 14, 6.0), (18, 18, 20, 20, 6.0)]), 480, 240)
    assert found is not None
    assert found.score > 0.9
    x0, y0, x1, y1 = found.box
    # Cells 6..14 of 24 across 480 px are 120..280 px; rows 4..10 of 24 across 240 px are 40..100 px (bilinear
    # upsampling blurs the edges by up to about a cell).
    assert x0 == pytest.approx(120, abs=480 / CELLS)
    assert x1 == pytest.approx(280, abs=480 / CELLS)
    assert y0 == pytest.approx(40, abs=240 / CELLS)
    assert y1 == pytest.approx(100, abs=240 / CELLS)


def test_nothing_above_the_threshold_finds_nothing():
    assert box_from_logits(_logits([(4, 4, 8, 8, -0.5)]), 100, 100) is None
    assert box_from_logits(_logits([(4, 4, 8, 8, -0.5)]), 100, 100, threshold=0.3) is not None


def test_box_iou():
    assert box_iou((0, 0, 10, 10), (0, 0, 10, 10)) == pytest.approx(1.0)
    assert box_iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(50 / 150)
    assert box_iou((0, 0, 1, 1), (2, 2, 3, 3)) == 0.0


class _FixedFinder:
    def __init__(self, found: FoundBox | None) -> None:
        self.found, self.calls = found, []

    def find(self, image, width, height):
        self.calls.append((image.size, width, height))
        return self.found


def _jpeg(width: int, height: int) -> Image.Image:
    buffer = io.BytesIO()
    Image.new("RGB", (width, height), (90, 120, 30)).save(buffer, format="JPEG")
    return Image.open(io.BytesIO(buffer.getvalue()))


def test_the_found_box_places_the_crop_and_the_clients_box_wins():
    found = FoundBox((400.0, 300.0, 800.0, 900.0), 0.9)
    finder = _FixedFinder(found)
    photo = load_upright(_jpeg(2000, 1500), None, 160, finder)
    assert photo.box_source == "found"
    assert photo.box == found.box
    assert photo.square == pytest.approx(square_box(found.box))
    ((decoded, width, height),) = finder.calls
    assert (width, height) == (2000, 1500)
    # Decoded for an object whose square spans 40 % of the short side: 600 px -> 160 px allows 1/2 (1000 x 750).
    assert decoded == (1000, 750)
    client = load_upright(_jpeg(2000, 1500), [10, 20, 110, 220], 160, finder)
    assert client.box_source == "client"
    assert client.box == (10, 20, 110, 220)
    assert len(finder.calls) == 1  # the finder never ran for the client's box


def test_one_piece_scores_its_mean_probability_as_several_pieces_do():
    one = box_from_logits(_logits([(4, 4, 10, 12, 2.0)]), 96, 96)
    two = box_from_logits(_logits([(4, 4, 10, 12, 2.0), (20, 20, 22, 22, 0.5)]), 96, 96)
    assert one is not None
    assert two is not None
    assert one.box == two.box
    assert one.score == pytest.approx(two.score, abs=1e-4)


def test_the_thumbnail_is_imagenet_normalised_nchw():
    from model.box_finder.runtime import thumbnail
    from model.preprocess import IMAGENET_MEAN, IMAGENET_STD

    rng = np.random.default_rng(0)
    image = Image.fromarray(rng.integers(0, 256, (2 * INPUT_SIZE, 2 * INPUT_SIZE, 3), dtype=np.uint8))
    got = thumbnail(image)
    assert got.shape == (1, 3, INPUT_SIZE, INPUT_SIZE)
    assert got.dtype == np.float32
    small = np.asarray(image.resize((INPUT_SIZE, INPUT_SIZE), Image.Resampling.BOX), dtype=np.float32) / 255
    expected = ((small - np.array(IMAGENET_MEAN)) / np.array(IMAGENET_STD)).transpose(2, 0, 1)
    assert np.abs(got[0] - expected).max() < 0.02  # the area filter by 2 is the 2 x 2 box mean, to a rounding


def test_no_object_found_crops_the_centred_square():
    photo = load_upright(_jpeg(300, 200), None, 160, _FixedFinder(None))
    assert photo.box_source == "centre"
    assert photo.square == (50.0, 0.0, 250.0, 200.0)
    assert load_upright(_jpeg(300, 200), None, 160).box_source == "centre"  # no finder at all


def test_a_jittered_box_is_seeded_near_the_mask_box_and_inside_the_photo():
    box = (100.0, 80.0, 200.0, 240.0)
    first = jitter_box(box, 320, 240, np.random.default_rng(3))
    assert first == jitter_box(box, 320, 240, np.random.default_rng(3))
    for seed in range(200):
        x0, y0, x1, y1 = jitter_box(box, 320, 240, np.random.default_rng(seed))
        assert 0 <= x0 < x1 <= 320
        assert 0 <= y0 < y1 <= 240
        assert 100 / 1.2 / 1.0001 <= x1 - x0 <= 100 * 1.2 * 1.0001
        assert abs((x0 + x1) / 2 - 150) <= 0.1 * 100 + 100 * 0.2 / 2 + 1e-6
        assert box_iou((x0, y0, x1, y1), box) > 0.4


def test_the_warp_moves_photo_and_mask_together():
    generator = torch.Generator().manual_seed(0)
    mask = torch.zeros(4, 1, 64, 64)
    mask[:, :, 20:40, 10:30] = 1.0
    photos, masks = _warp(mask.repeat(1, 3, 1, 1), mask, 48, generator)
    assert photos.shape == (4, 3, 48, 48)
    assert masks.shape == (4, 1, 48, 48)
    assert torch.allclose(photos, masks.expand_as(photos))


def test_augment_gives_normalised_photos_and_masks_in_range():
    generator = torch.Generator().manual_seed(1)
    photos = torch.randint(0, 256, (8, 64, 64, 3), dtype=torch.uint8)
    masks = torch.zeros(8, 64, 64, dtype=torch.uint8)
    masks[:, 16:48, 16:48] = 255
    out, alpha = augment(photos, masks, INPUT_SIZE, generator)
    assert out.shape == (8, 3, INPUT_SIZE, INPUT_SIZE)
    assert alpha.shape == (8, 1, INPUT_SIZE, INPUT_SIZE)
    assert torch.isfinite(out).all()
    assert alpha.min() >= 0
    assert alpha.max() <= 1
    assert alpha.sum() > 0

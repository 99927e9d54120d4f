"""Square crops and their encoding, against values worked out by hand."""

import numpy as np
import pytest
import torch
from PIL import Image

from model.preprocess import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    centre_square_box,
    crop_and_resize,
    crop_parameters,
    normalize_pixels,
    normalize_pixels_into,
    square_box,
)


def test_square_box_and_crop_parameters_of_an_off_centre_box():
    # 640 x 480 photo, box 200 x 400 at (100, 50): side 400 * 1.15 = 460 around the centre (200, 250).
    square = square_box((100, 50, 300, 450))
    assert square == pytest.approx((-30.0, 20.0, 430.0, 480.0))
    # cc = 2 * centre / 480 - 1 = (-1/6, 1/24); parameters = (-cc_x, -cc_y, 2 * 460 / 480).
    params = crop_parameters(square, 640, 480)
    assert params.tolist() == pytest.approx([1 / 6, -1 / 24, 23 / 12], abs=1e-6)


def test_centre_square_of_a_landscape_photo():
    square = centre_square_box(640, 480)
    assert square == (80.0, 0.0, 560.0, 480.0)
    assert crop_parameters(square, 640, 480).tolist() == pytest.approx([-1 / 3, 0.0, 2.0], abs=1e-6)


def test_training_jitter_shifts_by_a_fraction_of_the_side():
    square = square_box((0, 0, 100, 100), scale=1.2, shift=(0.05, -0.05))
    assert square == pytest.approx((0.0 - 10 + 6, -10 - 6, 110 + 6, 110 - 6))


def test_empty_box_is_refused():
    with pytest.raises(ValueError, match="empty"):
        square_box((10, 10, 10, 50))


def denormalise(tensor):
    mean, std = torch.tensor(IMAGENET_MEAN).view(3, 1, 1), torch.tensor(IMAGENET_STD).view(3, 1, 1)
    return tensor * std + mean


def test_crop_past_the_border_is_padded_black():
    white = Image.new("RGB", (100, 100), (255, 255, 255))
    crop = denormalise(crop_and_resize(white, (-50, 0, 50, 100), 32))
    assert crop.shape == (3, 32, 32)
    assert torch.allclose(crop[:, :, :16], torch.zeros(3, 32, 16), atol=1e-6)
    assert torch.allclose(crop[:, :, 16:], torch.ones(3, 32, 16), atol=1e-6)


def test_crop_samples_the_right_place_of_the_photo():
    # A horizontal ramp: the crop of columns 100-200 of a 400 px ramp spans those intensities.
    ramp = np.tile(np.linspace(0, 255, 400, dtype=np.float32), (50, 1)).astype(np.uint8)
    photo = Image.fromarray(np.stack([ramp] * 3, -1))
    crop = denormalise(crop_and_resize(photo, (100, 0, 150, 50), 10))[0]
    expected = (np.arange(10) * 5 + 2.5 + 100) / 399  # centres of the 10 output columns
    assert np.allclose(crop.mean(0).numpy(), expected, atol=0.01)


def test_large_photo_is_downsampled_with_antialiasing():
    # A fine checkerboard averaged down must come out mid-grey, not aliased black-and-white.
    board = ((np.indices((1200, 1200)).sum(0) % 2) * 255).astype(np.uint8)
    crop = denormalise(crop_and_resize(Image.fromarray(board).convert("RGB"), (0, 0, 1200, 1200), 32))
    assert abs(crop.mean().item() - 0.5) < 0.02
    assert crop.std().item() < 0.02


@pytest.mark.parametrize("square", [(40.0, 0.0, 280.0, 240.0), (-30.5, 10.0, 200.5, 240.5), (0.0, 0.0, 320.0, 320.0)])
def test_crop_pixels_equal_a_resize_pasted_on_black(square):
    # The fast path (a crop inside the photo is the resize itself) and the padded one give the pixels of the
    # plain recipe: resize the part inside the photo, paste it onto a black canvas.
    from model.preprocess import crop_and_resize_pixels

    rng = np.random.default_rng(0)
    photo = Image.fromarray(rng.integers(0, 256, (240, 320, 3), dtype=np.uint8))
    x0, y0, x1, y1 = square
    size = 64
    inside = (max(x0, 0.0), max(y0, 0.0), min(x1, 320.0), min(y1, 240.0))
    left, top = round((inside[0] - x0) * size / (x1 - x0)), round((inside[1] - y0) * size / (y1 - y0))
    right, bottom = round((inside[2] - x0) * size / (x1 - x0)), round((inside[3] - y0) * size / (y1 - y0))
    canvas = Image.new("RGB", (size, size))
    canvas.paste(photo.resize((right - left, bottom - top), Image.Resampling.BILINEAR, box=inside), (left, top))
    assert np.array_equal(crop_and_resize_pixels(photo, square, size), np.asarray(canvas))


def test_snapping_keeps_the_centre_to_half_a_pixel_and_rounds_the_side():
    from model.preprocess import snap_square_to_pixels

    assert snap_square_to_pixels((40.0, 0.0, 280.0, 240.0)) == (40, 0, 280, 240)
    # side 230.7 -> 231; centre x 84.95 -> 84.5
    assert snap_square_to_pixels((-30.4, 10.2, 200.3, 240.9)) == (-31, 10, 200, 241)
    x0, y0, x1, y1 = snap_square_to_pixels((0.3, 0.3, 1.1, 1.1))
    assert (x1 - x0, y1 - y0) == (1, 1)  # never empty


@pytest.mark.parametrize(
    ("square", "size"),
    [((40, 0, 280, 240), 160), ((100, 50, 400, 350), 224), ((-50, -20, 250, 280), 160), ((300, 300, 700, 700), 64)],
)
def test_the_services_torch_resize_gives_pillows_pixels(square, size):
    # The service resizes with torch (crop_and_resize_snapped), training and evaluation with Pillow: on a real
    # photo, inside it and past its border, the two agree to a fraction of a level, and a crop one output
    # pixel off does not (so the tolerance tells a right crop from a wrong one).
    from skimage import data

    from model.preprocess import crop_and_resize_pixels, crop_and_resize_snapped

    photo = Image.fromarray(data.astronaut())
    pillow = crop_and_resize_pixels(photo, square, size).astype(int)

    def torch_pixels(box):
        crop = crop_and_resize_snapped(photo, box, size)
        assert crop.dtype == torch.uint8
        assert crop.shape == (3, size, size)
        return crop.permute(1, 2, 0).numpy().astype(int)

    difference = np.abs(torch_pixels(square) - pillow)
    assert difference.mean() < 0.1
    assert (difference > 2).mean() < 0.01
    x0, y0, x1, y1 = square
    shift = max(1, round((x1 - x0) / size))
    assert np.abs(torch_pixels((x0 + shift, y0, x1 + shift, y1)) - pillow).mean() > 1.0


def test_a_square_wholly_outside_the_photo_is_black():
    from model.preprocess import crop_and_resize_snapped

    photo = Image.new("RGB", (100, 80), (200, 100, 50))
    assert crop_and_resize_snapped(photo, (150, 0, 250, 100), 32).max() == 0


def test_normalising_into_a_batch_slot_equals_normalize_pixels_and_touches_nothing_else():
    # predict_prepared normalises each set's uint8 crops straight into its slot of the padded batch.
    pixels = torch.randint(0, 256, (3, 3, 8, 8), dtype=torch.uint8)
    batch = torch.full((2, 4, 3, 8, 8), 7.0)
    normalize_pixels_into(batch[1, :3], pixels)
    assert torch.equal(batch[1, :3], normalize_pixels(pixels))
    assert (batch[0] == 7.0).all()
    assert (batch[1, 3] == 7.0).all()

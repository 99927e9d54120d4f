"""Decoding real photos: sniffing, JPEG draft mode, EXIF orientation, colour modes, boxes."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from PIL import Image
from skimage import data as skdata

from model.photo_crop import to_rgb
from model.preprocess import centre_square_box, crop_and_resize, normalize_pixels
from service.decoding import prepare_image, sniff_format
from service.errors import ErrorKind, ServiceError

SIZE = 64


def save(image: Image.Image, fmt: str, **options) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format=fmt, **options)
    return buffer.getvalue()


@pytest.fixture(scope="module")
def astronaut() -> Image.Image:
    return Image.fromarray(skdata.astronaut())


def test_sniffs_formats_from_bytes(astronaut):
    assert sniff_format(save(astronaut, "JPEG")) == "JPEG"
    assert sniff_format(save(astronaut, "PNG")) == "PNG"
    assert sniff_format(save(astronaut, "WEBP")) == "WEBP"
    assert sniff_format(save(astronaut, "GIF")) is None
    assert sniff_format(save(astronaut, "BMP")) is None
    assert sniff_format(b"") is None


def test_jpeg_draft_decoding_matches_a_full_decode(astronaut):
    """The drafted (1/8-scale DCT) crop is close to cropping the fully decoded photo."""
    big = astronaut.resize((2048, 2048))
    data = save(big, "JPEG", quality=95)
    pixels, params, _ = prepare_image(data, None, SIZE, 10**8, 0)
    full = Image.open(io.BytesIO(data))
    reference = crop_and_resize(full, centre_square_box(*full.size), SIZE)
    assert pixels.dtype == torch.uint8
    assert pixels.shape == (3, SIZE, SIZE)
    crop = normalize_pixels(pixels)
    assert torch.allclose(params, torch.tensor([0.0, 0.0, 2.0]), atol=1e-6)
    assert (crop - reference).abs().mean() < 0.05  # normalised units; a wrong crop differs by ~1


def test_exif_orientation_is_applied_and_boxes_are_in_displayed_pixels(astronaut):
    wide = astronaut.resize((400, 200))
    exif = Image.Exif()
    exif[0x0112] = 6  # stored sideways: displayed rotated 90 degrees, 200 x 400
    data = save(wide, "JPEG", quality=95, exif=exif.tobytes())
    upright = wide.transpose(Image.Transpose.ROTATE_270)
    assert upright.size == (200, 400)
    box = (20, 100, 180, 300)  # inside 200 x 400, outside x of nothing
    pixels, _, _ = prepare_image(data, box, SIZE, 10**8, 1)
    from model.preprocess import square_box

    reference = crop_and_resize(upright, square_box(box), SIZE)
    assert (normalize_pixels(pixels) - reference).abs().mean() < 0.08
    with pytest.raises(ServiceError, match=r"outside the image \(200 x 400"):
        prepare_image(data, (0, 0, 300, 100), SIZE, 10**8, 1)


@pytest.mark.parametrize("mode", ["L", "CMYK", "RGBA", "LA", "P", "I;16"])
def test_colour_modes_become_rgb(astronaut, mode):
    if mode == "I;16":
        grey = np.asarray(astronaut.convert("L"), dtype=np.uint16) * 257
        image = Image.fromarray(grey)
        assert image.mode == "I;16"
    else:
        image = astronaut.convert(mode)
    fmt = "JPEG" if mode in ("L", "CMYK") else "PNG"
    decoded = Image.open(io.BytesIO(save(image, fmt)))
    rgb = to_rgb(decoded)
    assert rgb.mode == "RGB"
    if mode == "I;16":  # rescaled, not clipped to white
        assert abs(np.asarray(rgb).mean() - np.asarray(astronaut.convert("L")).mean()) < 1.0
    pixels, _, _ = prepare_image(save(image, fmt), None, SIZE, 10**8, 0)
    assert pixels.dtype == torch.uint8
    assert pixels.shape == (3, SIZE, SIZE)
    assert 0 < pixels.float().mean() < 255


def test_decoding_errors_name_the_image_and_the_fix(astronaut):
    data = save(astronaut, "PNG")
    with pytest.raises(ServiceError) as raised:
        prepare_image(data[:200], None, SIZE, 10**8, 3)
    assert raised.value.kind is ErrorKind.INVALID_ARGUMENT
    assert "image 3" in raised.value.message
    with pytest.raises(ServiceError) as raised:
        prepare_image(data, None, SIZE, 1000, 2)
    assert raised.value.kind is ErrorKind.TOO_LARGE
    assert "512 x 512" in raised.value.message
    with pytest.raises(ServiceError) as raised:
        prepare_image(b"BM" + data, None, SIZE, 10**8, 0)
    assert raised.value.kind is ErrorKind.UNSUPPORTED_MEDIA


def test_crop_parameters_describe_the_snapped_square_the_model_is_shown(astronaut):
    # A sub-pixel box on a drafted JPEG: the crop is snapped to the drafted pixels, and the parameters are
    # those of the snapped square (in the photo's pixels), a fraction of a drafted pixel from the exact ones.
    from model.preprocess import crop_parameters, snap_square_to_pixels, square_box

    photo = astronaut.resize((1024, 768))
    data = save(photo, "JPEG", quality=95)
    box = (301.3, 200.7, 617.9, 541.1)
    pixels, params, _ = prepare_image(data, box, SIZE, 10**8, 0)
    exact = square_box(box)
    scale = 1 / 4  # 1024 x 768 drafted for a 64-pixel crop of a ~390-pixel square: 1/4
    snapped = snap_square_to_pixels([v * scale for v in exact])
    shown = [v / scale for v in snapped]
    assert torch.allclose(params, crop_parameters(shown, 1024, 768), atol=1e-6)
    assert not torch.allclose(params, crop_parameters(exact, 1024, 768), atol=1e-6)
    assert torch.allclose(params, crop_parameters(exact, 1024, 768), atol=2 * 2 / scale / 768)
    reference = crop_and_resize(photo, exact, SIZE)
    assert (normalize_pixels(pixels) - reference).abs().mean() < 0.08


@pytest.mark.parametrize("fmt", ["JPEG", "PNG"])
def test_the_service_crops_with_the_models_own_preprocessing(astronaut, tmp_path, fmt):
    """`aden evaluate --preprocess service` (model/data/co3d.py) and the service make the very same crop."""
    from model.data.co3d import served_crop

    photo = astronaut.resize((900, 600))
    path = tmp_path / f"photo.{fmt.lower()}"
    photo.save(path, format=fmt)
    box = (301.3, 200.7, 617.9, 541.1)
    pixels, params, _ = prepare_image(path.read_bytes(), box, SIZE, 10**8, 0)
    crop, served_params, size, used, _ = served_crop(path, box, SIZE)
    assert size == (900, 600)
    assert used == box
    assert torch.equal(normalize_pixels(pixels), crop)
    assert torch.equal(params, served_params)


def test_the_geometrys_photo_is_upright_grey_bounded_and_has_its_exif_focal_length(astronaut):
    """decode_grey (service/geometry.py's input): EXIF orientation applied, a big JPEG drafted by the decoder to no
    less than the 1024 px SIFT looks at, and the 35 mm-equivalent focal length read from EXIF."""
    from service.decoding import decode_grey

    exif = Image.Exif()
    exif[0x0112] = 6  # stored 3000 x 2000 sideways: displayed 2000 x 3000
    exif.get_ifd(0x8769)[0xA405] = 28  # FocalLengthIn35mmFilm
    data = save(astronaut.resize((3000, 2000)), "JPEG", quality=90, exif=exif.tobytes())
    grey, focal_35mm = decode_grey(data, 1024, 10**8, 0)
    assert grey.dtype == np.uint8
    assert grey.shape == (1500, 1000)  # upright; drafted at 1/2, the largest reduction still >= 1024 px across
    assert focal_35mm == 28
    plain, none = decode_grey(save(astronaut, "PNG"), 1024, 10**8, 0)
    assert plain.shape == (512, 512)
    assert none is None
    expected = np.asarray(to_rgb(astronaut).convert("L"))
    assert np.array_equal(plain, expected)
    with pytest.raises(ServiceError) as caught:
        decode_grey(data[:300], 1024, 10**8, 4)
    assert caught.value.kind is ErrorKind.INVALID_ARGUMENT
    assert "image 4" in caught.value.message


def test_the_geometrys_intrinsics_follow_the_exports_rule(astronaut):
    pytest.importorskip("cv2")
    from service import geometry
    from service.client.export import intrinsics_of

    exif = Image.Exif()
    exif.get_ifd(0x8769)[0xA405] = 50
    photos = [(save(astronaut.resize((900, 600)), "JPEG", exif=exif.tobytes()), 900), (save(astronaut, "PNG"), 512)]
    for data, width in photos:
        found = geometry.session_features(data, 10**8, 0)
        k = intrinsics_of(data)  # what `aden estimate --export` writes for the same photo
        # The features are in the pixels of the photo as decoded for them (a JPEG shrunk by its decoder): the same
        # camera as the export's once scaled to the photo's own pixels.
        decoded_width = 2 * found.intrinsics[0, 2]
        scale = width / decoded_width
        assert np.allclose(found.intrinsics[:2] * scale, [[k.fx, 0, k.cx], [0, k.fy, k.cy]])
        assert found.intrinsics[2, 2] == 1
        assert len(found) > 50
        assert 0.8 * decoded_width < found.points[:, 0].max() < decoded_width

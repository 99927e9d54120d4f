"""Encoded photo + optional box -> the model's crop: sniffing, limits, decoding, orientation, colour.

Runs in the preprocessing thread pool, never on the event loop. JPEGs are decoded at a reduced
scale (Pillow's draft mode: the DCT does the downscaling) when the crop still gets at least the
model's input size; boxes are in pixels of the photo as displayed, i.e. after its EXIF orientation.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence

import numpy as np
import torch
from PIL import Image, ImageOps, UnidentifiedImageError

from model.preprocess import (
    centre_square_box,
    crop_and_resize_snapped,
    crop_parameters,
    snap_square_to_pixels,
    square_box,
)
from service.errors import ServiceError, invalid, too_large, unsupported

Box = tuple[float, float, float, float]

# Magic numbers of the accepted formats; nothing else is ever handed to Pillow.
_SIGNATURES = (
    (b"\xff\xd8\xff", "JPEG"),
    (b"\x89PNG\r\n\x1a\n", "PNG"),
)
ACCEPTED_FORMATS = ("JPEG", "PNG", "WEBP")
_EXIF_ORIENTATION = 0x0112
_TRANSPOSED_ORIENTATIONS = {5, 6, 7, 8}  # 90-degree turns: width and height swap


def sniff_format(data: bytes) -> str | None:
    """The format named by the file's first bytes, or None when it is none we accept."""
    for signature, name in _SIGNATURES:
        if data.startswith(signature):
            return name
    if len(data) >= 12 and data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "WEBP"
    return None


def check_box(box: Sequence[float] | None, width: int, height: int, index: int) -> Box | None:
    """A box [x0, y0, x1, y1] inside the W x H photo with positive area, or a 422 saying what is wrong."""
    if box is None:
        return None
    if len(box) != 4:
        raise invalid(f"box of image {index} has {len(box)} numbers: give [x0, y0, x1, y1] in pixels, or null")
    x0, y0, x1, y1 = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
        raise invalid(f"box of image {index} has a non-finite number: {list(box)}")
    if not (x1 > x0 and y1 > y0):
        raise invalid(f"box of image {index} {list(box)} is empty: need x0 < x1 and y0 < y1")
    if x0 < 0 or y0 < 0 or x1 > width or y1 > height:
        raise invalid(
            f"box of image {index} {list(box)} is outside the image ({width} x {height} pixels after EXIF "
            "orientation): keep 0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height"
        )
    return x0, y0, x1, y1


def to_rgb(image: Image.Image) -> Image.Image:
    """Any decoded mode -> 8-bit RGB: 16-bit and float greys rescaled, alpha composited onto black."""
    if image.mode.startswith("I;16") or image.mode == "I":
        grey = np.clip(np.asarray(image, dtype=np.float32), 0, 65535) / 257.0
        return Image.fromarray(np.round(grey).astype(np.uint8), mode="L").convert("RGB")
    if image.mode == "F":
        grey = np.clip(np.asarray(image, dtype=np.float32), 0, 255)
        return Image.fromarray(np.round(grey).astype(np.uint8), mode="L").convert("RGB")
    if image.mode in ("RGBA", "LA", "PA", "RGBa", "La") or (image.mode == "P" and "transparency" in image.info):
        rgba = image.convert("RGBA")
        background = Image.new("RGBA", rgba.size, (0, 0, 0, 255))
        return Image.alpha_composite(background, rgba).convert("RGB")
    return image if image.mode == "RGB" else image.convert("RGB")


def prepare_image(
    data: bytes, box: Sequence[float] | None, image_size: int, max_pixels: int, index: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Encoded bytes -> (uint8 crop (3, S, S), crop parameters (3,)), or a ServiceError naming image `index`.

    The crop stays uint8: the predictor normalises a request's crops in the model's thread (normalize_pixels).
    Call it from a decode thread (service/decode_threads.py): the resize is a torch op.
    """
    fmt = sniff_format(data)
    if fmt is None:
        raise unsupported(
            f"image {index} is not JPEG, PNG or WebP (its first bytes are {data[:8]!r}); "
            "the format is read from the bytes, not from the file name"
        )
    try:
        image = Image.open(io.BytesIO(data), formats=[fmt])
        frames = getattr(image, "n_frames", 1)
        if frames > 1:  # APNG, animated WebP: which frame is the photo would be a guess
            raise unsupported(f"image {index} is animated ({frames} frames): send one still photo per view")
        raw_width, raw_height = image.size
        if raw_width * raw_height > max_pixels:
            raise too_large(
                f"image {index} has {raw_width} x {raw_height} = {raw_width * raw_height} pixels, over the limit of "
                f"{max_pixels}: downscale it (the model sees a {image_size} x {image_size} crop)"
            )
        orientation = image.getexif().get(_EXIF_ORIENTATION, 1) if fmt == "JPEG" else 1
        width, height = (raw_height, raw_width) if orientation in _TRANSPOSED_ORIENTATIONS else (raw_width, raw_height)
        checked = check_box(box, width, height, index) if fmt == "JPEG" else None
        if fmt == "JPEG":
            square = centre_square_box(width, height) if checked is None else square_box(checked)
            scale = image_size / (square[2] - square[0])
            if scale < 1:  # Pillow picks the largest 1/8..1/1 reduction that keeps at least this size
                image.draft(image.mode, (math.ceil(raw_width * scale), math.ceil(raw_height * scale)))
        image.load()
        ImageOps.exif_transpose(image, in_place=True)  # in place: an upright photo is not copied
        upright: Image.Image = image
    except ServiceError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as error:
        raise too_large(f"image {index} has too many pixels (limit {max_pixels}): {error}") from error
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as error:
        raise invalid(f"image {index} could not be decoded as {fmt} ({error}): send the complete file") from error
    if fmt != "JPEG":
        width, height = upright.size
        checked = check_box(box, width, height, index)
        square = centre_square_box(width, height) if checked is None else square_box(checked)
    rgb = to_rgb(upright)
    # The drafted photo is smaller than the original: scale the square into its pixels, snap it to them,
    # and tell the model the square it is shown (in the photo's pixels).
    fx, fy = rgb.width / width, rgb.height / height
    snapped = snap_square_to_pixels((square[0] * fx, square[1] * fy, square[2] * fx, square[3] * fy))
    shown = (snapped[0] / fx, snapped[1] / fy, snapped[2] / fx, snapped[3] / fy)
    return crop_and_resize_snapped(rgb, snapped, image_size), crop_parameters(shown, width, height)

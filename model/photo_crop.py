"""A photo file as the model is shown it: EXIF orientation, colour, the square crop and its parameters.

Part of the model's input contract: the service (service/decoding.py) crops every photo with these
functions after its own checks (format, size limits), and `aden evaluate --preprocess service`
(model/data/co3d.py) scores the same crops. JPEGs are decoded at a reduced scale (Pillow's draft mode:
the DCT does the downscaling) when the crop still gets at least the model's input size; boxes are in
pixels of the photo as displayed, i.e. after its EXIF orientation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from PIL import Image, ImageOps

from model.preprocess import (
    centre_square_box,
    crop_and_resize_snapped,
    crop_parameters,
    snap_square_to_pixels,
    square_box,
)

Box = tuple[float, float, float, float]
EXIF_ORIENTATION = 0x0112
_TRANSPOSED_ORIENTATIONS = {5, 6, 7, 8}  # 90-degree turns: width and height swap


class BoxError(ValueError):
    """A box that does not fit its photo; `detail` says how (the service puts the image's index before it)."""

    def __init__(self, detail: str) -> None:
        super().__init__(f"box {detail}")
        self.detail = detail


def check_box(box: Sequence[float] | None, width: int, height: int) -> Box | None:
    """A box [x0, y0, x1, y1] inside the W x H photo with positive area, or BoxError saying what is wrong."""
    if box is None:
        return None
    if len(box) != 4:
        raise BoxError(f"has {len(box)} numbers: give [x0, y0, x1, y1] in pixels, or null")
    x0, y0, x1, y1 = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
        raise BoxError(f"has a non-finite number: {list(box)}")
    if not (x1 > x0 and y1 > y0):
        raise BoxError(f"{list(box)} is empty: need x0 < x1 and y0 < y1")
    if x0 < 0 or y0 < 0 or x1 > width or y1 > height:
        raise BoxError(
            f"{list(box)} is outside the image ({width} x {height} pixels after EXIF orientation): "
            "keep 0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height"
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


@dataclass
class UprightPhoto:
    """A decoded photo turned upright, and the square to crop from it."""

    image: Image.Image  # a drafted JPEG is smaller than width x height
    width: int  # the photo as displayed
    height: int
    square: Box  # in displayed pixels


def _square(box: Box | None, width: int, height: int) -> Box:
    return centre_square_box(width, height) if box is None else square_box(box)


def load_upright(image: Image.Image, box: Sequence[float] | None, image_size: int) -> UprightPhoto:
    """An opened, not yet loaded photo -> decoded and upright, with its crop square.

    BoxError for a box that does not fit the displayed photo; Pillow's own errors for a broken file.
    """
    if image.format != "JPEG":  # only a JPEG's orientation is read before decoding; the others are decoded whole
        image.load()
        ImageOps.exif_transpose(image, in_place=True)
        width, height = image.size
        return UprightPhoto(image, width, height, _square(check_box(box, width, height), width, height))
    raw_width, raw_height = image.size
    orientation = image.getexif().get(EXIF_ORIENTATION, 1)
    width, height = (raw_height, raw_width) if orientation in _TRANSPOSED_ORIENTATIONS else (raw_width, raw_height)
    square = _square(check_box(box, width, height), width, height)
    scale = image_size / (square[2] - square[0])
    if scale < 1:  # Pillow picks the largest 1/8..1/1 reduction that keeps at least this size
        image.draft(image.mode, (math.ceil(raw_width * scale), math.ceil(raw_height * scale)))
    image.load()
    ImageOps.exif_transpose(image, in_place=True)  # in place: an upright photo is not copied
    return UprightPhoto(image, width, height, square)


def crop_upright(photo: UprightPhoto, image_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(uint8 crop (3, S, S), crop parameters (3,)) of an upright photo.

    The drafted photo is smaller than the original: the square is scaled into its pixels and snapped to
    them, and the parameters describe the square the model is shown (in the photo's pixels). Runs a torch
    resize: call it from a thread whose torch ops are single-threaded beside a running model.
    """
    rgb = to_rgb(photo.image)
    fx, fy = rgb.width / photo.width, rgb.height / photo.height
    square = photo.square
    snapped = snap_square_to_pixels((square[0] * fx, square[1] * fy, square[2] * fx, square[3] * fy))
    shown = (snapped[0] / fx, snapped[1] / fy, snapped[2] / fx, snapped[3] / fy)
    return crop_and_resize_snapped(rgb, snapped, image_size), crop_parameters(shown, photo.width, photo.height)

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
from typing import TYPE_CHECKING, Literal, Protocol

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

if TYPE_CHECKING:
    from model.box_finder.locate import FoundBox

Box = tuple[float, float, float, float]


def _square(box: Box | None, width: int, height: int) -> Box:
    return centre_square_box(width, height) if box is None else square_box(box)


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


BoxSource = Literal["client", "found", "centre"]
# With no box, the photo is decoded at the resolution that an object whose square spans this share of the photo's
# short side needs (a smaller object's crop is upsampled a little); the box is found on the decoded photo.
FIND_MIN_SQUARE_SHARE = 0.4


class BoxFinding(Protocol):
    """model/box_finder/runtime.py BoxFinder: the object's box in an upright RGB photo displayed at width x height."""

    def find(self, image: Image.Image, width: int, height: int) -> FoundBox | None: ...


@dataclass
class UprightPhoto:
    """A decoded photo turned upright, the object's box and the square to crop from it."""

    image: Image.Image  # a drafted JPEG is smaller than width x height
    width: int  # the photo as displayed
    height: int
    square: Box  # in displayed pixels
    box: Box  # the object's box the square is drawn around (the centred square itself when there is none)
    box_source: BoxSource  # the client's box, the finder's, or none of them: the centred square


def _displayed_size(image: Image.Image) -> tuple[int, int]:
    """A JPEG's (width, height) as displayed, read before decoding (EXIF orientations 5-8 swap them)."""
    raw_width, raw_height = image.size
    transposed = image.getexif().get(EXIF_ORIENTATION, 1) in _TRANSPOSED_ORIENTATIONS
    return (raw_height, raw_width) if transposed else (raw_width, raw_height)


def _decode(image: Image.Image, square_side: float | None, image_size: int) -> tuple[int, int]:
    """Decodes `image` in place and upright: a JPEG at the reduced scale that still gives a square of `square_side`
    displayed pixels the model's input size, the others whole. Returns the decoded (width, height): the displayed
    size, but for a drafted JPEG."""
    if image.format == "JPEG" and square_side is not None:
        raw_width, raw_height = image.size
        scale = image_size / square_side
        if scale < 1:  # Pillow picks the largest 1/8..1/1 reduction that keeps at least this size
            image.draft(image.mode, (math.ceil(raw_width * scale), math.ceil(raw_height * scale)))
    image.load()
    ImageOps.exif_transpose(image, in_place=True)  # in place: an upright photo is not copied
    return image.size


def load_upright(
    image: Image.Image, box: Sequence[float] | None, image_size: int, finder: BoxFinding | None = None
) -> UprightPhoto:
    """An opened, not yet loaded photo -> decoded and upright, with the object's box and its crop square.

    The box: the caller's when given (BoxError if it does not fit the displayed photo), else the finder's when it
    finds the object, else the centred square. Pillow's own errors for a broken file.
    """
    jpeg = image.format == "JPEG"  # only a JPEG's orientation is read before decoding; the others are decoded first
    width, height = _displayed_size(image) if jpeg else _decode(image, None, image_size)
    checked = check_box(box, width, height)
    if checked is not None or finder is None:
        square = _square(checked, width, height)
        if jpeg:
            _decode(image, square[2] - square[0], image_size)
        return UprightPhoto(image, width, height, square, checked or square, "client" if checked else "centre")
    if jpeg:
        _decode(image, FIND_MIN_SQUARE_SHARE * min(width, height), image_size)
    rgb = to_rgb(image)
    found = finder.find(rgb, width, height)
    if found is None:
        square = centre_square_box(width, height)
        return UprightPhoto(rgb, width, height, square, square, "centre")
    return UprightPhoto(rgb, width, height, square_box(found.box), found.box, "found")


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

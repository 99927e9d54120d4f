"""Encoded photo + optional box -> the model's crop: sniffing, the service's limits, and its error messages.

The crop itself (orientation, draft-mode decoding, colour, the snapped square) is the model's input
contract and lives in model/photo_crop.py; here the bytes are checked first and every failure becomes a
ServiceError naming the image. Runs in the preprocessing thread pool, never on the event loop.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from PIL import Image, ImageOps, UnidentifiedImageError

from model.photo_crop import Box, BoxError, BoxFinding, BoxSource, crop_upright, load_upright, to_rgb
from model.two_view.intrinsics import exif_focal_35mm
from service.errors import ServiceError, invalid, too_large, unsupported

# Magic numbers of the accepted formats; nothing else is ever handed to Pillow.
_SIGNATURES = (
    (b"\xff\xd8\xff", "JPEG"),
    (b"\x89PNG\r\n\x1a\n", "PNG"),
)
ACCEPTED_FORMATS = ("JPEG", "PNG", "WEBP")
# The smallest photo taken, on each side: the backbone's stride, the smallest input size model/config.py allows.
# Below it the model's crop is nearly all upsampling and the geometry's SIFT finds next to nothing.
MIN_IMAGE_SIDE = 32


def sniff_format(data: bytes) -> str | None:
    """The format named by the file's first bytes, or None when it is none we accept."""
    for signature, name in _SIGNATURES:
        if data.startswith(signature):
            return name
    if len(data) >= 12 and data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "WEBP"
    return None


def _open(data: bytes, max_pixels: int, index: int, what_is_seen: str) -> Image.Image:
    """The opened, not yet decoded photo after the format, animation and pixel-count checks (ServiceErrors);
    `what_is_seen`, what the photo is shrunk to, for the too-many-pixels message."""
    fmt = sniff_format(data)
    if fmt is None:
        raise unsupported(
            f"image {index} is not JPEG, PNG or WebP (its first bytes are {data[:8]!r}); "
            "the format is read from the bytes, not from the file name"
        )
    image = Image.open(io.BytesIO(data), formats=[fmt])
    frames = getattr(image, "n_frames", 1)
    if frames > 1:  # APNG, animated WebP: which frame is the photo would be a guess
        raise unsupported(f"image {index} is animated ({frames} frames): send one still photo per view")
    raw_width, raw_height = image.size
    if raw_width * raw_height > max_pixels:
        raise too_large(
            f"image {index} has {raw_width} x {raw_height} = {raw_width * raw_height} pixels, over the limit of "
            f"{max_pixels}: downscale it ({what_is_seen})"
        )
    if min(raw_width, raw_height) < MIN_IMAGE_SIDE:
        raise invalid(
            f"image {index} is {raw_width} x {raw_height} pixels, below the minimum of {MIN_IMAGE_SIDE} pixels on "
            f"each side: send a photo of at least {MIN_IMAGE_SIDE} x {MIN_IMAGE_SIDE} pixels"
        )
    return image


def _decoding_error(error: Exception, data: bytes, max_pixels: int, index: int) -> ServiceError:
    """Pillow's failure on image `index` as the ServiceError a caller is told."""
    if isinstance(error, Image.DecompressionBombError | Image.DecompressionBombWarning):
        return too_large(f"image {index} has too many pixels (limit {max_pixels}): {error}")
    fmt = sniff_format(data)
    return invalid(f"image {index} could not be decoded as {fmt} ({error}): send the complete file")


_PILLOW_ERRORS = (
    Image.DecompressionBombError,
    Image.DecompressionBombWarning,
    UnidentifiedImageError,
    OSError,
    ValueError,
    SyntaxError,
)


class PhotoBox(NamedTuple):
    """The box a photo's crop is drawn around, as every answer reports it."""

    box: Box  # [x0, y0, x1, y1] in pixels of the photo as displayed
    source: BoxSource  # "client", "found" (the box finder's) or "centre" (the centred square: no box)


class PreparedPhoto(NamedTuple):
    """A photo as the model is shown it, and the box its crop is drawn around."""

    crop: torch.Tensor  # uint8 (3, S, S)
    params: torch.Tensor  # (3,) crop parameters
    box: PhotoBox


def prepare_image(
    data: bytes,
    box: Sequence[float] | None,
    image_size: int,
    max_pixels: int,
    index: int,
    finder: BoxFinding | None = None,
) -> PreparedPhoto:
    """Encoded bytes -> the PreparedPhoto, or a ServiceError naming image `index`. Without a box, `finder` (the
    service's box finder, model/box_finder) finds the object; without either, the centred square is cropped.

    The crop stays uint8: the predictor normalises a request's crops in the model's thread (normalize_pixels).
    Call it from a decode thread (service/decode_threads.py): the resize and the finder are single-threaded.
    """
    try:
        image = _open(data, max_pixels, index, f"the model sees a {image_size} x {image_size} crop")
        upright = load_upright(image, box, image_size, finder)
    except ServiceError:
        raise
    except BoxError as error:
        raise invalid(f"box of image {index} {error.detail}") from None
    except _PILLOW_ERRORS as error:
        raise _decoding_error(error, data, max_pixels, index) from error
    crop, params = crop_upright(upright, image_size)
    return PreparedPhoto(crop, params, PhotoBox(upright.box, upright.box_source))


def decode_grey(data: bytes, max_side: int, max_pixels: int, index: int) -> tuple[np.ndarray, float | None]:
    """Encoded bytes -> (the whole photo upright (EXIF orientation) in 8-bit grey, its long side at most
    `max_side` pixels where the decoder can shrink it (a JPEG's draft mode: 1/2 .. 1/8 in the DCT), and its EXIF
    35 mm-equivalent focal length or None): what the geometry's SIFT features are found on
    (service/geometry.py). The same checks and errors as prepare_image (which reports them first)."""
    grey, focal_35mm, _ = decode_grey_sized(data, max_side, max_pixels, index)
    return grey, focal_35mm


def decode_grey_sized(
    data: bytes, max_side: int, max_pixels: int, index: int
) -> tuple[np.ndarray, float | None, tuple[int, int]]:
    """decode_grey's answer and the photo's own (width, height) as displayed (after its EXIF orientation): the
    pixels a client's intrinsics are given in."""
    try:
        image = _open(data, max_pixels, index, f"the geometry sees at most {max_side} pixels across")
        focal_35mm = exif_focal_35mm(image)
        width, height = image.size
        transposed = image.getexif().get(0x0112, 1) in (5, 6, 7, 8)  # EXIF orientations that swap the axes
        displayed = (height, width) if transposed else (width, height)
        if image.format == "JPEG":
            width, height = image.size
            scale = max_side / max(width, height)
            if scale < 1:  # Pillow picks the largest reduction that keeps at least this size
                image.draft("L", (math.ceil(width * scale), math.ceil(height * scale)))
        image.load()
        ImageOps.exif_transpose(image, in_place=True)
        grey = np.asarray(to_rgb(image).convert("L") if image.mode != "L" else image, dtype=np.uint8)
    except ServiceError:
        raise
    except _PILLOW_ERRORS as error:
        raise _decoding_error(error, data, max_pixels, index) from error
    return grey, focal_35mm, displayed

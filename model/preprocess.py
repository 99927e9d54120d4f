"""Image preprocessing shared by training, evaluation and the service: square crops and their encoding.

RelPose++'s recipe (shared/reference/protocol.md): a square box centred on the object's bounding box,
side = its longer extent times a scale (1.15 at evaluation); the crop is resized to the model's input
size and normalised with ImageNet statistics. The crop's place in the photo is passed to the model as
three numbers, so a crop still tells the network where in the original image it came from:

    cc = 2 * centre / min(W, H) - 1,    crop_parameters = [-cc_x, -cc_y, 2 * side / min(W, H)]
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from PIL import Image

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
EVAL_CROP_SCALE = 1.15

BoxXYXY = Sequence[float]


def square_box(
    box: BoxXYXY,
    scale: float = EVAL_CROP_SCALE,
    shift: tuple[float, float] = (0.0, 0.0),
) -> tuple[float, float, float, float]:
    """The square (x0, y0, x1, y1) centred on `box`, side = scale * longest side.

    `shift` moves the centre by that fraction of the side (training jitter); zero at evaluation.
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"box {tuple(box)} is empty: need x1 > x0 and y1 > y0")
    side = max(x1 - x0, y1 - y0) * scale
    cx = (x0 + x1) / 2 + shift[0] * side
    cy = (y0 + y1) / 2 + shift[1] * side
    return cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2


JITTER_SCALE = 0.2  # a sloppy box's sides are up to this share larger or smaller than the mask box's
JITTER_SHIFT = 0.1  # and its centre up to this share of the side off


def jitter_box(
    box: BoxXYXY,
    width: int,
    height: int,
    rng: np.random.Generator,
    scale: float = JITTER_SCALE,
    shift: float = JITTER_SHIFT,
) -> tuple[float, float, float, float]:
    """`box` made sloppy, as a user's tap or another detector gives it: each side scaled by a factor drawn
    log-uniformly in [1 / (1 + scale), 1 + scale], the centre moved by up to `shift` of each side, clipped to the
    W x H photo (`aden evaluate --boxes jitter`)."""
    x0, y0, x1, y1 = (float(v) for v in box)
    w, h = x1 - x0, y1 - y0
    sw, sh = np.exp(rng.uniform(-np.log1p(scale), np.log1p(scale), size=2))
    dx, dy = rng.uniform(-shift, shift, size=2)
    cx, cy = (x0 + x1) / 2 + dx * w, (y0 + y1) / 2 + dy * h
    w, h = w * sw, h * sh
    nx0, ny0 = max(0.0, cx - w / 2), max(0.0, cy - h / 2)
    nx1, ny1 = min(float(width), cx + w / 2), min(float(height), cy + h / 2)
    if nx1 - nx0 < 1 or ny1 - ny0 < 1:  # moved off the photo: keep the mask box
        return x0, y0, x1, y1
    return nx0, ny0, nx1, ny1


def centre_square_box(width: int, height: int) -> tuple[float, float, float, float]:
    """The largest centred square of a W x H image: the crop used when a caller gives no box."""
    side = min(width, height)
    x0, y0 = (width - side) / 2, (height - side) / 2
    return x0, y0, x0 + side, y0 + side


def crop_parameters(square: BoxXYXY, width: int, height: int) -> torch.Tensor:
    """RelPose++'s 3-number encoding of a square crop's place in a W x H photo (float32, shape (3,))."""
    x0, y0, x1, y1 = (float(v) for v in square)
    short = float(min(width, height))
    cc_x = 2 * ((x0 + x1) / 2) / short - 1
    cc_y = 2 * ((y0 + y1) / 2) / short - 1
    side = max(x1 - x0, y1 - y0)
    return torch.tensor([-cc_x, -cc_y, 2 * side / short], dtype=torch.float32)


def crop_and_resize_pixels(image: Image.Image, square: BoxXYXY, size: int) -> np.ndarray:
    """Crops `square` (it may extend past the photo: padded with black) and resizes it to size x size.

    Only the part inside the photo is resampled (Pillow's antialiased resize of a sub-pixel box), then
    pasted onto black: no padded copy of a large photo is ever made. Returns uint8 pixels (size, size, 3).
    """
    rgb = image if image.mode == "RGB" else image.convert("RGB")  # convert() copies even an RGB image
    x0, y0, x1, y1 = (float(v) for v in square)
    scale_x, scale_y = size / (x1 - x0), size / (y1 - y0)
    inside = (max(x0, 0.0), max(y0, 0.0), min(x1, float(rgb.width)), min(y1, float(rgb.height)))
    left, top = round((inside[0] - x0) * scale_x), round((inside[1] - y0) * scale_y)
    right, bottom = round((inside[2] - x0) * scale_x), round((inside[3] - y0) * scale_y)
    if (left, top, right, bottom) == (0, 0, size, size):  # all inside the photo: nothing to pad
        region = rgb.resize((size, size), Image.Resampling.BILINEAR, box=inside)
        return np.array(region)  # writable: torch.from_numpy warns on a read-only view
    canvas = Image.new("RGB", (size, size))
    if right > left and bottom > top:
        region = rgb.resize((right - left, bottom - top), Image.Resampling.BILINEAR, box=inside)
        canvas.paste(region, (left, top))
    return np.array(canvas)


PixelBox = tuple[int, int, int, int]


def snap_square_to_pixels(square: BoxXYXY) -> PixelBox:
    """The square's nearest whole-pixel square (x0, y0, x1, y1): same centre to half a pixel, side rounded."""
    x0, y0, x1, y1 = (float(v) for v in square)
    side = max(1, round(max(x1 - x0, y1 - y0)))
    left, top = round((x0 + x1 - side) / 2), round((y0 + y1 - side) / 2)
    return left, top, left + side, top + side


def crop_and_resize_snapped(image: Image.Image, square: PixelBox, size: int) -> torch.Tensor:
    """The service's crop: a whole-pixel square (black past the photo) resized to uint8 (3, size, size).

    torch's antialiased bilinear resize of uint8 pixels (AVX2) follows Pillow's filter: the pixels are
    crop_and_resize_pixels' to a fraction of a level on average, a few at sharp edges off by more (tested),
    and it is faster than Pillow's (docs/performance.md, preprocessing). It cannot take a sub-pixel box:
    the caller snaps the square (snap_square_to_pixels) and reports the snapped one in the crop
    parameters, so they describe exactly what the model sees.
    Only the part inside the photo is copied and resized, then placed on black. Runs torch ops: call it
    from a thread whose torch ops are single-threaded (service/decode_threads.py) beside a running model.
    """
    rgb = image if image.mode == "RGB" else image.convert("RGB")
    x0, y0, x1, y1 = square
    side = x1 - x0
    inside = (max(x0, 0), max(y0, 0), min(x1, rgb.width), min(y1, rgb.height))
    if inside[2] <= inside[0] or inside[3] <= inside[1]:
        return torch.zeros(size, size, 3, dtype=torch.uint8).permute(2, 0, 1)
    left, top = round((inside[0] - x0) * size / side), round((inside[1] - y0) * size / side)
    right, bottom = round((inside[2] - x0) * size / side), round((inside[3] - y0) * size / side)
    right, bottom = max(right, left + 1), max(bottom, top + 1)
    region = torch.from_numpy(np.array(rgb.crop(inside))).permute(2, 0, 1)[None]  # channels-last: the fast path
    resized = torch.nn.functional.interpolate(
        region, size=(bottom - top, right - left), mode="bilinear", antialias=True, align_corners=False
    )[0]
    if (left, top, right, bottom) == (0, 0, size, size):
        return resized
    canvas = torch.zeros(size, size, 3, dtype=torch.uint8)
    canvas[top:bottom, left:right] = resized.permute(1, 2, 0)
    return canvas.permute(2, 0, 1)


def crop_and_resize(image: Image.Image, square: BoxXYXY, size: int) -> torch.Tensor:
    """crop_and_resize_pixels, normalised: a float tensor (3, size, size) with ImageNet mean and std."""
    return normalize(crop_and_resize_pixels(image, square, size))


_MEAN = np.array(IMAGENET_MEAN, dtype=np.float32)
_STD = np.array(IMAGENET_STD, dtype=np.float32)
_MEAN_CHW, _STD_CHW = _MEAN.reshape(3, 1, 1), _STD.reshape(3, 1, 1)


def normalize(image: Image.Image | np.ndarray) -> torch.Tensor:
    """PIL RGB or uint8 (H, W, 3) pixels -> (3, H, W) float tensor with ImageNet normalisation.

    In numpy, single-threaded: torch's elementwise ops here would start its intra-op threads from every
    preprocessing thread, and beside a running model call those cost 20 ms instead of 0.3 (measured).
    """
    array = (np.asarray(image, dtype=np.float32) / np.float32(255.0) - _MEAN) / _STD  # (H, W, 3)
    return torch.from_numpy(np.ascontiguousarray(array.transpose(2, 0, 1)))


def pixels_chw(pixels: np.ndarray) -> torch.Tensor:
    """uint8 (H, W, 3) pixels -> uint8 (3, H, W), no copy (a channels-last view)."""
    return torch.from_numpy(pixels).permute(2, 0, 1)


def normalize_pixels(pixels: torch.Tensor) -> torch.Tensor:
    """uint8 (..., 3, H, W) -> float, ImageNet-normalised: `normalize`'s formula, equal to it bit for bit.

    The service hands the model uint8 crops and the predictor normalises them here, in the model's thread,
    a request's crops at once: in the decode threads the same arithmetic cost a quarter of each image's CPU (measured).
    """
    return normalize_pixels_into(torch.empty(pixels.shape, dtype=torch.float32), pixels)


def normalize_pixels_into(out: torch.Tensor, pixels: torch.Tensor) -> torch.Tensor:
    """normalize_pixels written into `out` (float32, pixels' shape), the same arithmetic in place: one buffer
    instead of four temporaries.

    In numpy, on the calling thread: torch's in-place ops woke its OpenMP team, whose threads then spin-wait on
    the cores while the ONNX Runtime call that follows starts its own (the served call measured 1.1 ms slower)."""
    array = out.numpy()
    np.divide(pixels.numpy(), np.float32(255.0), out=array, dtype=np.float32)
    array -= _MEAN_CHW
    array /= _STD_CHW
    return out


def stack_crops(crops: Sequence[torch.Tensor]) -> torch.Tensor:
    """(3, S, S) crops (float, or uint8 pixels) -> (N, 3, S, S), copied by numpy: a torch copy this size runs
    on torch's intra-op threads, and from a thread beside a running model call that took ~100 ms instead of ~1
    (measured)."""
    return torch.from_numpy(np.stack([crop.numpy() for crop in crops]))

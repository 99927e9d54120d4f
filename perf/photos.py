"""Real JPEG photos for benchmarks and load tests, made with Pillow from the photographs scikit-image ships.

No file is committed: the views are cut from real photos (a cat, a coffee cup, a rocket, an astronaut,
a motorcycle stereo pair) at a fixed seed, cropped to the requested aspect ratio and resized; a 12 MP
photo is an upscaled one with a little sensor-like grain, so its JPEG carries about as much entropy as a
camera's (an upscaled smooth image would decode faster than a real 12 MP photo).
"""

from __future__ import annotations

import functools
import io

import numpy as np
from PIL import Image

# Colour photographs in skimage.data, in a fixed order (motorcycle_left/right are a real stereo pair).
PHOTO_NAMES = ("chelsea", "coffee", "rocket", "astronaut", "motorcycle_left", "motorcycle_right")
TWELVE_MP = (4000, 3000)


@functools.cache
def real_photos() -> tuple[Image.Image, ...]:
    """The shipped colour photographs as RGB images (skimage.data; needs scikit-image)."""
    try:
        from skimage import data
    except ImportError as error:  # pragma: no cover - the dev / bench extras install it
        raise RuntimeError("real photos come from scikit-image: pip install 'aden-pose[bench]'") from error
    photos = []
    for name in PHOTO_NAMES:
        if name.startswith("motorcycle"):
            left, right, _ = data.stereo_motorcycle()
            array = left if name.endswith("left") else right
        else:
            array = getattr(data, name)()
        photos.append(Image.fromarray(np.asarray(array)).convert("RGB"))
    return tuple(photos)


def fit(photo: Image.Image, width: int, height: int, shift: float = 0.0) -> Image.Image:
    """The largest crop of `photo` with the aspect ratio width:height (moved by `shift` in -1..1 of the
    slack along the long side), resized to width x height."""
    target = width / height
    w, h = photo.size
    if w / h > target:  # too wide: crop the width
        cw, ch = round(h * target), h
    else:
        cw, ch = w, round(w / target)
    x0 = round((w - cw) / 2 * (1 + shift))
    y0 = round((h - ch) / 2 * (1 + shift))
    cropped = photo.crop((x0, y0, x0 + cw, y0 + ch))
    return cropped.resize((width, height), Image.Resampling.BICUBIC)


def add_grain(image: Image.Image, sigma: float, seed: int) -> Image.Image:
    rng = np.random.default_rng(seed)
    array = np.asarray(image, dtype=np.float32) + rng.normal(0.0, sigma, (image.height, image.width, 1))
    return Image.fromarray(np.clip(array, 0, 255).astype(np.uint8))


def encode_jpeg(image: Image.Image, quality: int = 90) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format="JPEG", quality=quality)
    return buffer.getvalue()


def jpeg_views(count: int, width: int = 640, height: int = 480, quality: int = 90, seed: int = 0) -> list[bytes]:
    """`count` distinct JPEG views of width x height, cut from the real photos (grain on large sizes)."""
    photos = real_photos()
    rng = np.random.default_rng(seed)
    views = []
    for index in range(count):
        photo = photos[index % len(photos)]
        image = fit(photo, width, height, shift=float(rng.uniform(-0.5, 0.5)))
        if width * height > 2_000_000:
            image = add_grain(image, sigma=3.0, seed=seed + index)
        views.append(encode_jpeg(image, quality))
    return views


def stereo_views(count: int, width: int = 640, height: int = 480, quality: int = 90) -> list[bytes]:
    """`count` JPEG views of width x height that overlap with parallax: the motorcycle stereo pair's left and right
    photos in turn, left first. Each right view's pair with the first is one a two-view solver trusts; a left
    view is the first one again (the same pixels: its pair's rotation is the identity, trusted by the set's
    every-pair geometry, service/geometry.py)."""
    left, right = (fit(photo, width, height) for photo in real_photos()[-2:])
    return [encode_jpeg(left if index % 2 == 0 else right, quality) for index in range(count)]


def twelve_megapixel_jpeg(seed: int = 0, quality: int = 90) -> bytes:
    """One 4000 x 3000 JPEG of a real photo (upscaled, with grain)."""
    return jpeg_views(1, *TWELVE_MP, quality=quality, seed=seed)[0]

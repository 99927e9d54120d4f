"""What a client sends, checked before it is sent: 2-10 readable images, one box (or None) per image, top_k, and
the geometry switch."""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from service.client.results import PoseServiceError

# A path, the encoded bytes of a file, or a PIL image (sent as PNG).
ImageInput = Any  # str | Path | bytes | bytearray | memoryview | PIL.Image.Image


# The model's limits (model.inference.MIN_IMAGES / MAX_IMAGES, equal by a test), without importing torch here.
MIN_IMAGES, MAX_IMAGES = 2, 10


def bad_input(message: str) -> PoseServiceError:
    return PoseServiceError("bad_input", message)


@dataclass(frozen=True)
class Request:
    images: list[bytes]
    names: list[str]
    boxes: list[list[float] | None] | None
    top_k: int | None
    geometry: bool = False  # the photos' matches guide the ranking (the server's `geometry` switch)


def read_image(image: ImageInput, index: int) -> tuple[str, bytes]:
    """(name, encoded bytes) of one photo: a path, the file's bytes or a PIL image (sent as PNG)."""
    data, name = _read(image, index)
    return name, data


def _read(image: ImageInput, index: int) -> tuple[bytes, str]:
    if isinstance(image, str | Path):
        path = Path(image)
        if not path.exists():
            raise bad_input(f"image {index} ({path}): no such file")
        if not path.is_file():
            raise bad_input(f"image {index} ({path}): not a file")
        try:
            return path.read_bytes(), path.name
        except OSError as error:
            raise bad_input(f"image {index} ({path}): cannot be read ({error.strerror})") from error
    if isinstance(image, bytes | bytearray | memoryview):
        return bytes(image), f"image{index}"
    if hasattr(image, "save") and hasattr(image, "size"):  # a PIL image
        buffer = io.BytesIO()
        image.save(buffer, format="PNG")
        return buffer.getvalue(), f"image{index}.png"
    raise bad_input(f"image {index}: give a path, the file's bytes or a PIL image, not {type(image).__name__}")


def parse_boxes_text(text: str) -> list[list[float] | None]:
    """`--boxes`: a JSON list (one [x0, y0, x1, y1] in pixels or null per image), or @FILE holding one."""
    source = "--boxes"
    if text.startswith("@"):
        path = Path(text[1:])
        try:
            text, source = path.read_text(), str(path)
        except OSError as error:
            raise bad_input(f"--boxes {text}: cannot read {path} ({error.strerror})") from error
    try:
        boxes = json.loads(text)
    except json.JSONDecodeError as error:
        raise bad_input(f"{source} is not valid JSON ({error.msg}): give e.g. '[null, [10, 20, 200, 220]]'") from error
    return boxes


def check_boxes(boxes: Any, count: int) -> list[list[float] | None] | None:
    if boxes is None:
        return None
    if not isinstance(boxes, list | tuple):
        raise bad_input("boxes must be a list with one [x0, y0, x1, y1] (pixels) or None per image")
    if len(boxes) != count:
        raise bad_input(f"give one box (or None) per image: {count} images, {len(boxes)} boxes")
    out: list[list[float] | None] = []
    for index, box in enumerate(boxes):
        if box is None:
            out.append(None)
            continue
        numbers = isinstance(box, list | tuple) and len(box) == 4
        numbers = numbers and all(isinstance(v, int | float) and not isinstance(v, bool) for v in box)
        if not numbers or not all(math.isfinite(v) for v in box):
            raise bad_input(f"box of image {index} must be [x0, y0, x1, y1] (4 finite numbers, pixels), got {box!r}")
        x0, y0, x1, y1 = (float(v) for v in box)
        if not (x0 < x1 and y0 < y1):
            raise bad_input(f"box of image {index} must have x0 < x1 and y0 < y1, got {list(box)}")
        out.append([x0, y0, x1, y1])
    return out if any(b is not None for b in out) else None


def build_request(
    images: Sequence[ImageInput], boxes: Any = None, top_k: int | None = None, geometry: bool = False
) -> Request:
    if isinstance(images, str | Path | bytes):
        raise bad_input("images must be a list of 2-10 photos, not a single one")
    images = list(images)
    if not MIN_IMAGES <= len(images) <= MAX_IMAGES:
        raise bad_input(f"give {MIN_IMAGES}-{MAX_IMAGES} photos of one object, got {len(images)}")
    if top_k is not None and (isinstance(top_k, bool) or not isinstance(top_k, int) or top_k < 1):
        raise bad_input(f"top_k must be a positive integer, got {top_k!r}")
    if not isinstance(geometry, bool):
        raise bad_input(f"geometry must be True or False, got {geometry!r}")
    read = [_read(image, index) for index, image in enumerate(images)]
    for index, (data, name) in enumerate(read):
        if not data:
            raise bad_input(f"image {index} ({name}) is empty")
    return Request(
        images=[data for data, _ in read],
        names=[name for _, name in read],
        boxes=check_boxes(boxes, len(images)),
        top_k=top_k,
        geometry=geometry,
    )

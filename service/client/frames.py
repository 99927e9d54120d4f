"""The frames of a capture session, read lazily in order: a folder of photos (sorted by name), a video file's frames
(through OpenCV's VideoCapture, each sent as a JPEG), or photo files as given."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from service.client.inputs import ImageInput, bad_input, read_image

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp")
VIDEO_JPEG_QUALITY = 95


def frames_of(sources: Iterable[ImageInput] | str | Path) -> Iterator[tuple[str, bytes]]:
    """(name, encoded bytes) of each frame, in order. `sources`: one folder or video path, or any mix of photo paths,
    encoded bytes, PIL images and (name, bytes) pairs (a folder or video among them gives all its frames in turn)."""
    if isinstance(sources, str | Path):
        sources = [sources]
    count = 0
    for source in sources:
        if isinstance(source, tuple) and len(source) == 2 and isinstance(source[0], str):
            yield source[0], bytes(source[1])
            count += 1
        elif isinstance(source, str | Path) and Path(source).is_dir():
            photos = sorted(p for p in Path(source).iterdir() if p.is_file() and p.suffix.lower() in PHOTO_SUFFIXES)
            if not photos:
                raise bad_input(f"{source}: a folder without photos ({', '.join(PHOTO_SUFFIXES)})")
            for path in photos:
                yield read_image(path, count)
                count += 1
        elif isinstance(source, str | Path) and Path(source).suffix.lower() not in PHOTO_SUFFIXES:
            for frame in video_frames(Path(source)):
                yield frame
                count += 1
        else:
            yield read_image(source, count)
            count += 1


def video_frames(path: Path) -> Iterator[tuple[str, bytes]]:
    """A video's frames in order, each encoded as a JPEG, named `video.mp4#00012`."""
    if not path.is_file():
        raise bad_input(f"{path}: no such file or folder")
    try:
        import cv2
    except ImportError as error:
        raise bad_input(f"{path}: reading a video needs OpenCV (pip install opencv-python-headless)") from error
    capture: Any = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise bad_input(f"{path}: OpenCV cannot read it as a video; give a folder of photos, or photo files")
        index = 0
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            encoded, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, VIDEO_JPEG_QUALITY])
            if not encoded:
                raise bad_input(f"{path}: frame {index} could not be encoded as JPEG")
            yield f"{path.name}#{index:05d}", data.tobytes()
            index += 1
        if index == 0:
            raise bad_input(f"{path}: OpenCV read no frame from it; give a folder of photos, or photo files")
    finally:
        capture.release()

"""Poses out to 3D reconstruction tools: a COLMAP text model and a nerfstudio transforms.json.

Conventions converted here (ours: model/geometry.py, OpenCV world-to-camera X_cam = R X + t):
- COLMAP images.txt stores the same world-to-camera pose, as QW QX QY QZ (scalar first) and TX TY TZ,
  with OpenCV camera axes (x right, y down, z forward): only the quaternion order changes.
- nerfstudio's transform_matrix is camera-to-world with OpenGL/Blender camera axes (x right, y up,
  z backward): c2w_gl = [R^T | -R^T t] @ diag(1, -1, -1, 1).
The service does not estimate intrinsics: the focal length comes from the photo's EXIF 35 mm-equivalent
focal length when present, else from an assumed field of view (`DEFAULT_FOV_DEG` across the longer side);
the principal point is the image centre, with no distortion (model/two_view/intrinsics.py, the rule the
service's `geometry` switch uses too). Translations carry the service's scale
(the first camera at unit distance from the object), so the scene is defined up to that scale.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from model.two_view.intrinsics import DEFAULT_FOV_DEG, exif_focal_35mm, focal_length_px
from service.client.results import PoseEstimate, PoseServiceError

FORMATS = ("colmap", "nerfstudio")
OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])  # flips camera y and z (its own inverse)


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True)
class Frame:
    """One camera: its image's file name, world-to-camera R (3, 3) and t (3), OpenCV axes, and intrinsics."""

    name: str
    rotation: np.ndarray
    translation: np.ndarray
    intrinsics: Intrinsics


def matrix_to_quaternion_wxyz(rotation: np.ndarray) -> np.ndarray:
    """A rotation matrix as a unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method, stable everywhere)."""
    r = np.asarray(rotation, dtype=np.float64)
    trace = np.trace(r)
    if trace > max(r[0, 0], r[1, 1], r[2, 2]):
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] >= r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    quaternion = np.array(q) / np.linalg.norm(q)
    return -quaternion if quaternion[0] < 0 else quaternion


def quaternion_wxyz_to_matrix(q: Sequence[float]) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def nerfstudio_matrix(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """OpenCV world-to-camera (R, t) -> nerfstudio's 4x4 camera-to-world with OpenGL camera axes."""
    c2w = np.eye(4)
    c2w[:3, :3] = rotation.T
    c2w[:3, 3] = -rotation.T @ translation
    return c2w @ OPENGL_FROM_OPENCV


def from_nerfstudio_matrix(matrix: Any) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `nerfstudio_matrix`: (R, t) world-to-camera, OpenCV axes."""
    c2w = np.asarray(matrix, dtype=np.float64) @ OPENGL_FROM_OPENCV
    rotation = c2w[:3, :3].T
    return rotation, -rotation @ c2w[:3, 3]


def intrinsics_of(data: bytes, fov_deg: float = DEFAULT_FOV_DEG) -> Intrinsics:
    """Size (as displayed, after EXIF orientation, as the service sees the photo) and a focal length."""
    from PIL import Image, ImageOps, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as image:
            focal_35 = exif_focal_35mm(image)
            width, height = ImageOps.exif_transpose(image).size
    except (UnidentifiedImageError, OSError) as error:
        raise PoseServiceError("bad_input", f"cannot read the image's size for the export: {error}") from error
    focal = focal_length_px(width, height, focal_35, fov_deg)  # the rule the service's geometry uses too
    return Intrinsics(width, height, focal, focal, width / 2.0, height / 2.0)


def frames_of(estimate: PoseEstimate, images: Sequence[bytes], fov_deg: float = DEFAULT_FOV_DEG) -> list[Frame]:
    """The best hypothesis of each image as a Frame (file names made unique)."""
    if len(images) != len(estimate.images):
        raise PoseServiceError("bad_input", f"{len(estimate.images)} poses but {len(images)} images to export")
    seen: set[str] = set()
    frames = []
    for image, data in zip(estimate.images, images, strict=True):
        name = Path(image.name).name or f"image{image.index}"
        stem, suffix = Path(name).stem, Path(name).suffix
        count = 1
        while name in seen:
            count += 1
            name = f"{stem}_{count}{suffix}"
        seen.add(name)
        best = image.best
        frames.append(Frame(name, best.rotation, best.translation, intrinsics_of(data, fov_deg)))
    return frames


def write_colmap(directory: Path, frames: Sequence[Frame]) -> list[Path]:
    """cameras.txt (one PINHOLE camera per image), images.txt, and an empty points3D.txt."""
    directory.mkdir(parents=True, exist_ok=True)
    cameras = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    cameras.append(f"# Number of cameras: {len(frames)}")
    images = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {len(frames)}, mean observations per image: 0",
    ]
    for number, frame in enumerate(frames, start=1):
        k = frame.intrinsics
        cameras.append(f"{number} PINHOLE {k.width} {k.height} {k.fx!r} {k.fy!r} {k.cx!r} {k.cy!r}")
        q = matrix_to_quaternion_wxyz(frame.rotation)
        values = " ".join(repr(float(v)) for v in (*q, *frame.translation))
        images.extend([f"{number} {values} {number} {frame.name}", ""])
    points = ["# 3D point list with one line of data per point:", "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[]"]
    points.append("# Number of points: 0, mean track length: 0")
    paths = [directory / "cameras.txt", directory / "images.txt", directory / "points3D.txt"]
    for path, lines in zip(paths, (cameras, images, points), strict=True):
        path.write_text("\n".join(lines) + "\n")
    return paths


def read_colmap(directory: Path) -> list[Frame]:
    """A COLMAP text model's cameras (PINHOLE, SIMPLE_PINHOLE) and images, in image-id order."""
    cameras: dict[int, Intrinsics] = {}
    for line in (directory / "cameras.txt").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        fields = line.split()
        camera_id, model, width, height, params = int(fields[0]), fields[1], int(fields[2]), int(fields[3]), fields[4:]
        values = [float(v) for v in params]
        if model == "PINHOLE":
            cameras[camera_id] = Intrinsics(width, height, *values[:4])
        elif model == "SIMPLE_PINHOLE":
            cameras[camera_id] = Intrinsics(width, height, values[0], values[0], values[1], values[2])
        else:
            raise ValueError(f"camera {camera_id}: model {model} is not read here (PINHOLE, SIMPLE_PINHOLE)")
    lines = [line for line in (directory / "images.txt").read_text().splitlines() if not line.startswith("#")]
    frames = []
    for header in lines[0::2]:  # every image has a pose line, then a line of 2D points (maybe empty)
        if not header.strip():
            continue
        fields = header.split()
        image_id, values, camera_id, name = int(fields[0]), [float(v) for v in fields[1:8]], int(fields[8]), fields[9]
        frame = Frame(name, quaternion_wxyz_to_matrix(values[:4]), np.array(values[4:7]), cameras[camera_id])
        frames.append((image_id, frame))
    return [frame for _, frame in sorted(frames, key=lambda item: item[0])]


def write_nerfstudio(directory: Path, frames: Sequence[Frame], image_folder: str = "images") -> Path:
    """transforms.json with per-frame intrinsics (camera_model OPENCV, no distortion)."""
    directory.mkdir(parents=True, exist_ok=True)
    body = {
        "camera_model": "OPENCV",
        "frames": [
            {
                "file_path": f"{image_folder}/{frame.name}" if image_folder else frame.name,
                "transform_matrix": nerfstudio_matrix(frame.rotation, frame.translation).tolist(),
                "fl_x": frame.intrinsics.fx,
                "fl_y": frame.intrinsics.fy,
                "cx": frame.intrinsics.cx,
                "cy": frame.intrinsics.cy,
                "w": frame.intrinsics.width,
                "h": frame.intrinsics.height,
            }
            for frame in frames
        ],
    }
    path = directory / "transforms.json"
    path.write_text(json.dumps(body, indent=2) + "\n")
    return path


def read_nerfstudio(path: Path) -> list[Frame]:
    """Frames of a transforms.json (a file, or the folder holding it); intrinsics per frame or global."""
    if path.is_dir():
        path = path / "transforms.json"
    body = json.loads(path.read_text())
    frames = []
    for frame in body["frames"]:

        def value(key: str, entry: dict[str, Any] = frame) -> Any:
            return entry.get(key, body.get(key))

        rotation, translation = from_nerfstudio_matrix(frame["transform_matrix"])
        k = Intrinsics(int(value("w")), int(value("h")), value("fl_x"), value("fl_y"), value("cx"), value("cy"))
        frames.append(Frame(Path(frame["file_path"]).name, rotation, translation, k))
    return frames


def export(
    estimate: PoseEstimate,
    images: Sequence[bytes],
    fmt: str,
    directory: Path,
    fov_deg: float = DEFAULT_FOV_DEG,
    copy_images: bool = True,
) -> list[Path]:
    """Writes the best pose of every image in `fmt` (colmap or nerfstudio) under `directory`, with the images."""
    if fmt not in FORMATS:
        raise PoseServiceError("bad_input", f"export format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if directory.exists() and not directory.is_dir():
        raise PoseServiceError("bad_input", f"export directory {directory} exists and is not a directory")
    frames = frames_of(estimate, images, fov_deg)
    if fmt == "colmap":
        written = write_colmap(directory / "sparse" / "0", frames)
    else:
        written = [write_nerfstudio(directory, frames)]
    if copy_images:
        (directory / "images").mkdir(parents=True, exist_ok=True)
        for frame, data in zip(frames, images, strict=True):
            target = directory / "images" / frame.name
            target.write_bytes(data)
            written.append(target)
    return written

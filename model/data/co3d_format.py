"""The CO3D v2 files on disk: annotation I/O and CO3D's camera convention, in one place.

CO3D v2 (facebookresearch/co3d, `co3d/dataset/data_types.py`) stores per category:

- ``<category>/frame_annotations.jgz``: a gzipped JSON list of frame records (`sequence_name`,
  `frame_number`, `frame_timestamp`, `image{path, size=[H, W]}`, `depth`, `mask{path, mass}`,
  `viewpoint{R, T, focal_length, principal_point, intrinsics_format}`, `meta`);
- ``<category>/sequence_annotations.jgz``: sequence records with `viewpoint_quality_score`;
- ``<category>/set_lists/set_lists_fewview_dev.json``: ``{"train"|"val"|"test": [[seq, frame, path]]}``.

All paths inside are relative to the dataset root (the folder that holds the category folders).

Cameras are PyTorch3D's: row vectors, ``X_cam = X_world @ R + T``, camera axes x left, y up, z forward,
intrinsics in NDC. Pixel coordinates here are continuous: pixel (i, j) covers [j, j+1) x [i, i+1), so
NDC +-1 are the image edges exactly (PyTorch3D's own definition) and a pixel's centre is at +0.5.
"""

from __future__ import annotations

import gzip
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from model.geometry import opencv_from_pytorch3d, pytorch3d_from_opencv

FRAME_ANNOTATIONS = "frame_annotations.jgz"
SEQUENCE_ANNOTATIONS = "sequence_annotations.jgz"
SET_LIST_DIR = "set_lists"
FEWVIEW_DEV_SET_LIST = "set_lists_fewview_dev.json"
# The set lists' splits; test_seen: new sequences of training objects (data v2, model/data/pool.py).
SPLITS = ("train", "val", "test", "test_seen")
# CO3D v2 writes intrinsics normalised by half the shorter image side.
ISOTROPIC = "ndc_isotropic"
NORM_IMAGE_BOUNDS = "ndc_norm_image_bounds"
INTRINSICS_FORMATS = (ISOTROPIC, NORM_IMAGE_BOUNDS)


def read_jgz(path: str | Path) -> Any:
    """Reads a gzipped JSON file (.jgz), CO3D's annotation format."""
    with gzip.open(path, "rt", encoding="utf-8") as f:
        return json.load(f)


def write_jgz(path: str | Path, data: Any) -> None:
    """Writes `data` as gzipped JSON; mtime=0 so that identical content gives identical bytes."""
    payload = json.dumps(data, separators=(",", ":")).encode("utf-8")
    with open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as f:
        f.write(payload)


def _ndc_rescale(image_hw: Sequence[int], intrinsics_format: str) -> torch.Tensor:
    """Pixels per NDC unit along (x, y) for an image of size (H, W), as PyTorch3D's CO3D loader computes it."""
    h, w = (float(v) for v in image_hw)
    if intrinsics_format == NORM_IMAGE_BOUNDS:
        return torch.tensor([w / 2, h / 2], dtype=torch.float64)
    if intrinsics_format == ISOTROPIC:
        s = min(w, h) / 2
        return torch.tensor([s, s], dtype=torch.float64)
    raise ValueError(f"unknown intrinsics_format {intrinsics_format!r}; CO3D uses one of {INTRINSICS_FORMATS}")


def pixel_intrinsics_from_ndc(
    focal_length: Sequence[float], principal_point: Sequence[float], image_hw: Sequence[int], intrinsics_format: str
) -> torch.Tensor:
    """CO3D/PyTorch3D NDC intrinsics -> OpenCV pixel matrix K (3, 3), float64.

    NDC x points left and y up, so the principal point flips: c_px = (W/2, H/2) - p_ndc * rescale.
    """
    rescale = _ndc_rescale(image_hw, intrinsics_format)
    h, w = (float(v) for v in image_hw)
    f = torch.tensor(focal_length, dtype=torch.float64) * rescale
    c = torch.tensor([w / 2, h / 2], dtype=torch.float64) - torch.tensor(principal_point, dtype=torch.float64) * rescale
    return torch.tensor([[f[0], 0.0, c[0]], [0.0, f[1], c[1]], [0.0, 0.0, 1.0]], dtype=torch.float64)


def ndc_from_pixel_intrinsics(
    k: torch.Tensor, image_hw: Sequence[int], intrinsics_format: str = ISOTROPIC
) -> tuple[list[float], list[float]]:
    """Inverse of `pixel_intrinsics_from_ndc`: K (3, 3) -> (focal_length [2], principal_point [2]) in NDC."""
    rescale = _ndc_rescale(image_hw, intrinsics_format)
    h, w = (float(v) for v in image_hw)
    k = k.to(torch.float64)
    f = torch.stack([k[0, 0], k[1, 1]]) / rescale
    p = (torch.tensor([w / 2, h / 2], dtype=torch.float64) - torch.stack([k[0, 2], k[1, 2]])) / rescale
    return f.tolist(), p.tolist()


def opencv_camera(viewpoint: dict, image_hw: Sequence[int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A CO3D `viewpoint` record -> OpenCV world-to-camera (R (3, 3), t (3,)) and pixel K (3, 3), float64."""
    r = torch.tensor(viewpoint["R"], dtype=torch.float64)
    t = torch.tensor(viewpoint["T"], dtype=torch.float64)
    r_cv, t_cv = opencv_from_pytorch3d(r, t)
    # CO3D v1 files carry no `intrinsics_format`; PyTorch3D then assumes the image-bounds one.
    fmt = viewpoint.get("intrinsics_format", NORM_IMAGE_BOUNDS)
    k = pixel_intrinsics_from_ndc(viewpoint["focal_length"], viewpoint["principal_point"], image_hw, fmt)
    return r_cv, t_cv, k


def co3d_viewpoint(
    r_cv: torch.Tensor, t_cv: torch.Tensor, k: torch.Tensor, image_hw: Sequence[int], intrinsics_format: str = ISOTROPIC
) -> dict:
    """OpenCV world-to-camera pose and pixel K -> a CO3D v2 `viewpoint` record (PyTorch3D, NDC)."""
    r_p3d, t_p3d = pytorch3d_from_opencv(r_cv.to(torch.float64), t_cv.to(torch.float64))
    focal, principal = ndc_from_pixel_intrinsics(k, image_hw, intrinsics_format)
    return {
        "R": r_p3d.tolist(),
        "T": t_p3d.tolist(),
        "focal_length": focal,
        "principal_point": principal,
        "intrinsics_format": intrinsics_format,
    }


def frame_record(
    sequence_name: str,
    frame_number: int,
    timestamp: float,
    image_path: str,
    image_hw: Sequence[int],
    mask_path: str,
    mask_mass: float,
    viewpoint: dict,
    meta: dict | None = None,
) -> dict:
    """One entry of `frame_annotations.jgz`, with CO3D v2's field names (no depth maps are written)."""
    return {
        "sequence_name": sequence_name,
        "frame_number": int(frame_number),
        "frame_timestamp": float(timestamp),
        "image": {"path": image_path, "size": [int(image_hw[0]), int(image_hw[1])]},
        "depth": None,
        "mask": {"path": mask_path, "mass": float(mask_mass)},
        "viewpoint": viewpoint,
        "meta": meta or {},
    }


def sequence_record(sequence_name: str, category: str, quality: float = 1.0) -> dict:
    """One entry of `sequence_annotations.jgz` (no video or point cloud is written)."""
    return {
        "sequence_name": sequence_name,
        "category": category,
        "video": None,
        "point_cloud": None,
        "viewpoint_quality_score": float(quality),
    }


def read_category(category_dir: str | Path) -> tuple[list[dict], list[dict], dict]:
    """(frame records, sequence records, fewview dev set list) of one category folder."""
    category_dir = Path(category_dir)
    needed = [
        category_dir / FRAME_ANNOTATIONS,
        category_dir / SEQUENCE_ANNOTATIONS,
        category_dir / SET_LIST_DIR / FEWVIEW_DEV_SET_LIST,
    ]
    missing = [str(p) for p in needed if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{category_dir} is not a CO3D v2 category folder: missing {', '.join(missing)}")
    frames = read_jgz(needed[0])
    sequences = read_jgz(needed[1])
    with open(needed[2], encoding="utf-8") as f:
        set_list = json.load(f)
    return frames, sequences, set_list


def list_categories(root: str | Path) -> list[str]:
    """Category folders under a CO3D v2 root (those holding a frame_annotations.jgz), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"CO3D root {root} does not exist")
    return sorted(p.name for p in root.iterdir() if (p / FRAME_ANNOTATIONS).is_file())

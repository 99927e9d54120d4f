"""A tiny CO3D v2 category written by hand, field by field, in PyTorch3D's convention (not with model.data's writer).

Photos are 200 x 100 (W x H): red left of x = 70, blue from x = 70, so crops can be checked by colour.
Cameras are placed in OpenCV terms (looking at POINT from distance RADIUS) and converted here with
PyTorch3D's definition written out: X_cam_p3d = X @ R + T with axes x left, y up.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
from PIL import Image

CATEGORY = "toycat"
W, H = 200, 100
POINT = np.array([1.0, 2.0, 3.0])  # every camera of seq_good looks at it
RADIUS = 3.0
FOCAL_NDC = 2.0  # ndc_isotropic: 2.0 * min(W, H) / 2 = 100 px
PRINCIPAL_NDC = (0.1, -0.2)  # -> cx = 100 - 0.1 * 50 = 95, cy = 50 + 0.2 * 50 = 60

# (rows, cols) inclusive rectangles of the masks of seq_good, and single soft pixels (row, col, value).
GOOD_RECTS = [((20, 59), (50, 89)), ((30, 49), (100, 139)), ((10, 80), (10, 60)), None, ((0, 99), (0, 199))]
GOOD_SOFT = {1: [(60, 95, 110), (5, 5, 100)]}  # 110/255 = 0.43 > 0.4 counts; 100/255 = 0.39 does not


def look_at_opencv(centre: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV world-to-camera (R, t) of a camera at `centre` whose z axis points at `target` (y down ~ -up)."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z])
    return r, -r @ centre


def p3d_from_opencv(r: np.ndarray, t: np.ndarray) -> tuple[list, list]:
    """PyTorch3D row-vector extrinsics: X_p3d = F (R X + t) with F = diag(-1, -1, 1), as X @ R_p3d + T_p3d."""
    f = np.diag([-1.0, -1.0, 1.0])
    return (f @ r).T.tolist(), (f @ t).tolist()


def good_cameras(n: int = 5) -> list[tuple[np.ndarray, np.ndarray]]:
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        centre = POINT + RADIUS * np.array([np.cos(a), np.sin(a), 0.3 + 0.1 * i])
        centre = POINT + RADIUS * (centre - POINT) / np.linalg.norm(centre - POINT)
        cams.append(look_at_opencv(centre, POINT))
    return cams


def _photo() -> Image.Image:
    rgb = np.zeros((H, W, 3), dtype=np.uint8)
    rgb[:, :70] = (255, 0, 0)
    rgb[:, 70:] = (0, 0, 255)
    return Image.fromarray(rgb)


def _mask(rect, soft=()) -> Image.Image:
    m = np.zeros((H, W), dtype=np.uint8)
    if rect is not None:
        (r0, r1), (c0, c1) = rect
        m[r0 : r1 + 1, c0 : c1 + 1] = 255
    for r, c, v in soft:
        m[r, c] = v
    return Image.fromarray(m, mode="L")


def _frame(seq: str, k: int, r: np.ndarray, t: np.ndarray) -> dict:
    rp, tp = p3d_from_opencv(r, t)
    return {
        "sequence_name": seq,
        "frame_number": 10 * k + 1,  # not the index: the loader must keep numbers and indices apart
        "frame_timestamp": 0.1 * k,
        "image": {"path": f"{CATEGORY}/{seq}/images/frame{10 * k + 1:06d}.jpg", "size": [H, W]},
        "depth": None,
        "mask": {"path": f"{CATEGORY}/{seq}/masks/frame{10 * k + 1:06d}.png", "mass": 1.0},
        "viewpoint": {
            "R": rp,
            "T": tp,
            "focal_length": [FOCAL_NDC, FOCAL_NDC],
            "principal_point": list(PRINCIPAL_NDC),
            "intrinsics_format": "ndc_isotropic",
        },
        "meta": {},
    }


def write_fixture(root: Path) -> Path:
    """Writes the category under `root` and returns `root`. Sequences and what the loader must do with them:

    seq_good (train, quality 0.9): 5 frames, frame index 3 has an empty mask -> 4 frames kept;
    seq_lowq (train, quality 0.5): not > 0.5 -> dropped; seq_badT (train): one |T| = 1e6 -> dropped;
    seq_baddet (train): a reflection (det R = -1) -> dropped; seq_test (test, quality 1.0): 6 frames.
    """
    cat = root / CATEGORY
    frames, sequences, set_list = [], [], {"train": [], "val": [], "test": []}
    cams = good_cameras()
    plan = {
        "seq_good": ("train", 0.9, cams, GOOD_RECTS),
        "seq_lowq": ("train", 0.5, cams, [GOOD_RECTS[0]] * 5),
        "seq_badT": ("train", 0.9, cams[:4] + [(cams[4][0], np.array([1e6, 0.0, 0.0]))], [GOOD_RECTS[0]] * 5),
        "seq_baddet": ("train", 0.9, cams[:4] + [(-cams[4][0], cams[4][1])], [GOOD_RECTS[0]] * 5),
        "seq_test": ("test", 1.0, good_cameras(6), [GOOD_RECTS[0]] * 6),
    }
    for seq, (split, quality, seq_cams, rects) in plan.items():
        (cat / seq / "images").mkdir(parents=True)
        (cat / seq / "masks").mkdir(parents=True)
        sequences.append({"sequence_name": seq, "category": CATEGORY, "video": None, "point_cloud": None,
                          "viewpoint_quality_score": quality})  # fmt: skip
        for k, ((r, t), rect) in enumerate(zip(seq_cams, rects, strict=True)):
            record = _frame(seq, k, r, t)
            frames.append(record)
            _photo().save(root / record["image"]["path"], quality=100, subsampling=0)
            soft = GOOD_SOFT.get(k, []) if seq == "seq_good" else []
            _mask(rect, soft).save(root / record["mask"]["path"])
            set_list[split].append([seq, record["frame_number"], record["image"]["path"]])
    with gzip.open(cat / "frame_annotations.jgz", "wt") as f:
        json.dump(frames, f)
    with gzip.open(cat / "sequence_annotations.jgz", "wt") as f:
        json.dump(sequences, f)
    (cat / "set_lists").mkdir()
    (cat / "set_lists" / "set_lists_fewview_dev.json").write_text(json.dumps(set_list))
    return root

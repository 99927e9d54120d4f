"""`aden box-finder sets`: does the set help find the object? Each photo's box against a set-consensus rule.

The object is what every photo of a set shows; a prop or a neighbour merged into one photo's box makes that box much
larger than the set's others. The rule tried: where a photo's box is over OUTLIER times the set's median size (the
longer side over the photo's shorter side), raise the threshold step by step until its box is at most SETTLED times
the median. Both are scored by IoU with the mask boxes on whole sequences of a split.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from model.box_finder.locate import FoundBox, box_from_logits, box_iou
from model.box_finder.runtime import BoxFinder, thumbnail
from model.data.co3d import build_index
from model.data.co3d_format import list_categories

OUTLIER, SETTLED = 1.4, 1.25
RAISED_THRESHOLDS = (0.5, 0.6, 0.7, 0.8, 0.9)


def _size(found: FoundBox, width: int, height: int) -> float:
    x0, y0, x1, y1 = found.box
    return max(x1 - x0, y1 - y0) / min(width, height)


def consensus_boxes(maps: list[np.ndarray], sizes: list[tuple[int, int]], threshold: float) -> list[FoundBox | None]:
    """Each photo's box, re-thresholded where it is an outlier of the set (see the module's docstring)."""
    found = [box_from_logits(m, w, h, threshold) for m, (w, h) in zip(maps, sizes, strict=True)]
    known = [_size(f, w, h) for f, (w, h) in zip(found, sizes, strict=True) if f is not None]
    if not known:
        return found
    median = float(np.median(known))
    out = []
    for logits, (w, h), box in zip(maps, sizes, found, strict=True):
        if box is not None and _size(box, w, h) > OUTLIER * median:
            for raised in RAISED_THRESHOLDS:
                tighter = box_from_logits(logits, w, h, raised)
                if tighter is None:
                    break
                box = tighter
                if _size(box, w, h) <= SETTLED * median:
                    break
        out.append(box)
    return out


def _summary(ious: list[float]) -> dict[str, float]:
    a = np.array(ious)
    return {"iou_mean": float(a.mean()), "iou_median": float(np.median(a)), "share_below_0.5": float((a < 0.5).mean())}


def set_study(root: Path, split: str, per_category: int, finder: BoxFinder) -> dict:
    per_photo, consensus, changed, sequences = [], [], 0, 0
    for category in list_categories(root):
        for entry in build_index(root, category, split, min_frames=2)[:per_category]:
            sequences += 1
            maps, sizes = [], []
            for frame in entry.frames:
                with Image.open(root / frame.image_path) as image:
                    rgb = image.convert("RGB")
                maps.append(finder.logits(thumbnail(rgb))[0, 0])
                sizes.append(rgb.size)
            truths = [tuple(frame.bbox) for frame in entry.frames]
            alone = [box_from_logits(m, w, h, finder.threshold) for m, (w, h) in zip(maps, sizes, strict=True)]
            together = consensus_boxes(maps, sizes, finder.threshold)
            for a, t, truth in zip(alone, together, truths, strict=True):
                per_photo.append(box_iou(a.box, truth) if a else 0.0)
                consensus.append(box_iou(t.box, truth) if t else 0.0)
                changed += a != t
    return {
        "split": split,
        "sequences": sequences,
        "photos": len(per_photo),
        "changed": changed,
        "per_photo": _summary(per_photo),
        "consensus": _summary(consensus),
        "rule": {"outlier": OUTLIER, "settled": SETTLED, "raised_thresholds": list(RAISED_THRESHOLDS)},
    }

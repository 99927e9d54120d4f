"""The finder's mask logits -> the object's box in the photo's pixels.

The map is upsampled to the squashed photo's INPUT_SIZE pixels and thresholded; of its connected pieces the one with
the most probability mass is the object (a prop or a shadow that the map half-believes is a smaller piece). The
box is that piece's extent, scaled back to the photo, as the renders' mask boxes are drawn (max corner + 1), so a
found box and a mask box are comparable pixel for pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from model.box_finder.network import INPUT_SIZE

Box = tuple[float, float, float, float]
DEFAULT_THRESHOLD = 0.5


@dataclass(frozen=True)
class FoundBox:
    """The object's box [x0, y0, x1, y1] in pixels of the photo as displayed, and how sure the finder is of it."""

    box: Box
    score: float  # mean foreground probability inside the chosen piece, in [threshold, 1]


def box_from_logits(
    logits: np.ndarray, width: int, height: int, threshold: float = DEFAULT_THRESHOLD
) -> FoundBox | None:
    """(h, w) mask logits of a W x H photo -> its FoundBox, or None when nothing reaches `threshold`."""
    small = 1.0 / (1.0 + np.exp(-logits.astype(np.float32)))
    probability = cv2.resize(small, (INPUT_SIZE, INPUT_SIZE), interpolation=cv2.INTER_LINEAR)
    foreground = (probability > threshold).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(foreground, connectivity=8)
    if count <= 1:
        return None
    if count == 2:  # one piece, the usual case: its mean probability without a weighted bincount (4x faster)
        best, score = 1, float(cv2.mean(probability, mask=foreground)[0])
    else:
        masses = np.bincount(labels.ravel(), weights=probability.ravel(), minlength=count)
        masses[0] = 0.0  # label 0 is the background
        best = int(np.argmax(masses))
        score = float(masses[best] / stats[best, cv2.CC_STAT_AREA])
    x, y, w, h = (int(v) for v in stats[best, :4])
    sx, sy = width / INPUT_SIZE, height / INPUT_SIZE
    return FoundBox((x * sx, y * sy, (x + w) * sx, (y + h) * sy), score)


def box_iou(a: Box, b: Box) -> float:
    """Intersection over union of two [x0, y0, x1, y1] boxes."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    inter = max(0.0, w) * max(0.0, h)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0

"""A photo's pinhole intrinsics when nothing calibrated it: the focal length from EXIF, else an assumed field of view.

One rule for the service's geometry (service/geometry.py) and the client's exports (service/client/export.py):
the focal length comes from the photo's EXIF 35 mm-equivalent focal length when present (35 mm film is 36 mm
across its longer side), else from `DEFAULT_FOV_DEG` across the photo's longer side; the principal point is the
image centre, with no distortion; sizes are of the photo as displayed (after its EXIF orientation).
numpy and the standard library only (the client imports this without torch or OpenCV).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

DEFAULT_FOV_DEG = 60.0
EXIF_IFD = 0x8769  # the Exif sub-IFD, where the focal length tags live
EXIF_FOCAL_35MM = 0xA405  # FocalLengthIn35mmFilm, millimetres
FILM_LONG_SIDE_MM = 36.0


def exif_focal_35mm(image: Any) -> float | None:
    """The 35 mm-equivalent focal length (mm) of an opened PIL image, or None when its EXIF has none (or is broken)."""
    try:
        exif = image.getexif()
        value = exif.get_ifd(EXIF_IFD).get(EXIF_FOCAL_35MM) if exif else None
    except (OSError, ValueError, TypeError, KeyError, SyntaxError):
        return None
    try:
        focal = float(value) if value else 0.0
    except (TypeError, ValueError):
        return None
    return focal if math.isfinite(focal) and focal > 0 else None


def focal_length_px(
    width: int, height: int, focal_35mm: float | None = None, fov_deg: float = DEFAULT_FOV_DEG
) -> float:
    """The focal length in pixels of a width x height photo (as displayed)."""
    longer = max(width, height)
    if focal_35mm:
        return float(focal_35mm) * longer / FILM_LONG_SIDE_MM
    return longer / (2.0 * math.tan(math.radians(fov_deg) / 2.0))


def camera_matrix(width: int, height: int, focal_px: float) -> np.ndarray:
    """The 3x3 pixel intrinsics K (float64): square pixels, the principal point at the centre."""
    return np.array([[focal_px, 0.0, width / 2.0], [0.0, focal_px, height / 2.0], [0.0, 0.0, 1.0]])

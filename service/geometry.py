"""The `geometry` switch of a request (issue 18): the photos' SIFT features and the matches of each pair.

A request with geometry on has each photo decoded a second time, whole and in grey, at most
model/two_view/settings.py's FEATURE_MAX_SIDE pixels across (JPEGs shrunk by the decoder, service/decoding.py:
decode_grey), its intrinsics from EXIF or the assumed field of view (model/two_view/intrinsics.py), and its SIFT
features found; then each pair (image 1, image i) is matched and its essential matrix fitted. Both are jobs in the
engine's decode threads (one a photo, then one a pair); the predictor uses the pairs to guide its ranking
(model/inference.py: predict_prepared's `geometry`). OpenCV is imported on the first such request only, so
a server without it still serves every request that leaves geometry off.
"""

from __future__ import annotations

import importlib.util
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from model.two_view.intrinsics import DEFAULT_FOV_DEG, camera_matrix, focal_length_px
from model.two_view.settings import (
    FEATURE_MAX_SIDE,
    MAX_FEATURES,
    SESSION_CONTRAST_THRESHOLD,
    SESSION_FEATURE_MAX_SIDE,
    SESSION_MAX_FEATURES,
)
from service.decoding import decode_grey, decode_grey_sized

if TYPE_CHECKING:
    from model.two_view.epipolar import PairGeometry
    from model.two_view.features import ImageFeatures


def available() -> bool:
    """Whether this server can compute geometry (OpenCV is installed)."""
    return importlib.util.find_spec("cv2") is not None


@cache
def _opencv_single_threaded() -> None:
    """OpenCV's own thread pool off: each decode thread runs one job on its own core, beside the model's
    threads (as the decode threads' torch ops are, service/decode_threads.py); requests run in parallel
    across the pool instead. OpenCV's thread count is process-wide, so it is set once."""
    import cv2

    cv2.setNumThreads(1)


def photo_features(data: bytes, max_pixels: int, index: int, fov_deg: float = DEFAULT_FOV_DEG) -> ImageFeatures:
    """Encoded bytes of image `index` -> its SIFT features, in pixels of the photo as decoded here (its
    intrinsics in the same pixels). A ServiceError for a photo that cannot be decoded (prepare_image has
    the same checks and is the one whose error a request reports)."""
    _opencv_single_threaded()
    from model.two_view.features import sift_features

    grey, focal_35mm = decode_grey(data, FEATURE_MAX_SIDE, max_pixels, index)
    height, width = grey.shape
    intrinsics = camera_matrix(width, height, focal_length_px(width, height, focal_35mm, fov_deg))
    return sift_features(grey, intrinsics, max_side=FEATURE_MAX_SIDE, max_features=MAX_FEATURES)


def session_features(
    data: bytes, max_pixels: int, index: int, intrinsics: tuple[float, float, float, float] | None = None
) -> ImageFeatures:
    """A capture session's frame (or a photo of the every-pair geometry) -> its SIFT features at the session's
    bounds (model/two_view/settings.py). `intrinsics`: the client's (fx, fy, cx, cy) in pixels of the photo as
    displayed, else EXIF's focal length or the assumed field of view."""
    _opencv_single_threaded()
    from model.two_view.features import sift_features

    grey, focal_35mm, (width, height) = decode_grey_sized(data, SESSION_FEATURE_MAX_SIDE, max_pixels, index)
    rows, cols = grey.shape
    if intrinsics is None:
        k = camera_matrix(cols, rows, focal_length_px(cols, rows, focal_35mm, fov_deg=DEFAULT_FOV_DEG))
    else:  # the client's pixels to the decoded ones (a JPEG may be decoded at 1/2 .. 1/8)
        fx, fy, cx, cy = intrinsics
        sx, sy = cols / width, rows / height
        k = np.array([[fx * sx, 0.0, (cx + 0.5) * sx - 0.5], [0.0, fy * sy, (cy + 0.5) * sy - 0.5], [0.0, 0.0, 1.0]])
    return sift_features(
        grey,
        k,
        max_side=SESSION_FEATURE_MAX_SIDE,
        max_features=SESSION_MAX_FEATURES,
        contrast_threshold=SESSION_CONTRAST_THRESHOLD,
    )


def match_pair(reference: ImageFeatures, other: ImageFeatures) -> PairGeometry:
    """The pair (image 1, image i): its ratio-test matches and essential matrix (model/two_view/epipolar.py)."""
    _opencv_single_threaded()
    from model.two_view.epipolar import pair_geometry

    return pair_geometry(reference, other)

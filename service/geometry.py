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

from model.two_view.intrinsics import DEFAULT_FOV_DEG, camera_matrix, focal_length_px
from model.two_view.settings import FEATURE_MAX_SIDE, MAX_FEATURES
from service.decoding import decode_grey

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


def match_pair(reference: ImageFeatures, other: ImageFeatures) -> PairGeometry:
    """The pair (image 1, image i): its ratio-test matches and essential matrix (model/two_view/epipolar.py)."""
    _opencv_single_threaded()
    from model.two_view.epipolar import pair_geometry

    return pair_geometry(reference, other)

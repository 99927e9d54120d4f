"""The `geometry` switch of a request (issues 18 and 30): the photos' SIFT features, every pair's relative pose, and
the rotations averaged over the trusted pairs.

A request with geometry on has each photo decoded a second time, whole and in grey, at most model/two_view/
settings.py's SESSION_FEATURE_MAX_SIDE pixels across (JPEGs shrunk by the decoder, service/decoding.py), its
intrinsics from EXIF or the assumed field of view (model/two_view/intrinsics.py), and its SIFT features found;
then every pair (i, j) is matched and its relative pose fitted by poselib's LO-RANSAC (45 pairs for 10 photos),
and the rotations are averaged over the trusted pairs, which gives each photo its evidence
(model/multiview/evidence.py). A capture session's frames have the same features (session_features). All are jobs
in the engine's decode threads (one a photo, one a pair, one for the averaging); the predictor uses the evidence to
guide its ranking (model/inference.py: predict_prepared's `geometry`). OpenCV, poselib and scipy are imported on the
first such request only, so a server without them still serves every request that leaves geometry off.
"""

from __future__ import annotations

import importlib.util
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from model.two_view.intrinsics import DEFAULT_FOV_DEG, camera_matrix, focal_length_px
from model.two_view.settings import (
    SESSION_CONTRAST_THRESHOLD,
    SESSION_FEATURE_MAX_SIDE,
    SESSION_MAX_FEATURES,
)
from service.decoding import decode_grey_sized

if TYPE_CHECKING:
    from model.multiview.evidence import FrameEvidence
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


def match_set_pair(a: ImageFeatures, b: ImageFeatures) -> PairGeometry:
    """The pair (photo i, photo j), i < j: its ratio-test matches and poselib's relative pose, trusted on inliers
    alone (model/multiview/view_graph.py says why the homography rule is not applied across a set)."""
    _opencv_single_threaded()
    from model.multiview.view_graph import NO_HOMOGRAPHY_RULE
    from model.two_view.relative_pose import poselib_pair

    return poselib_pair(a, b, max_homography_ratio=NO_HOMOGRAPHY_RULE)


def photo_evidence(count: int, pairs: dict[tuple[int, int], PairGeometry]) -> list[FrameEvidence | None]:
    """A set's `count` photos and its fitted pairs {(i, j): pair} -> each photo's evidence (None for photo 1 and
    for the photos the trusted pairs do not connect to it)."""
    from model.multiview.evidence import set_evidence

    return set_evidence(count, pairs)

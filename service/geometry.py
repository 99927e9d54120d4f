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

A client's intrinsics are bounded against the photo's size here (check_intrinsics), before any matching: poselib
fails on a principal point of 1e30, and no library's exception may reach a client. Whatever still fails inside
the features, the matching or the averaging of a capture session degrades that frame to the model's answer
(features_or_none, add_or_skip); a unary request's failure is contained by the engine (service/engine.py).
"""

from __future__ import annotations

import copy
import importlib.util
import logging
import math
from dataclasses import fields
from functools import cache
from typing import TYPE_CHECKING, Any

import numpy as np

from model.two_view.intrinsics import DEFAULT_FOV_DEG, camera_matrix, focal_length_px
from model.two_view.settings import (
    SESSION_CONTRAST_THRESHOLD,
    SESSION_FEATURE_MAX_SIDE,
    SESSION_MAX_FEATURES,
)
from service.decoding import decode_grey_sized
from service.errors import ServiceError, invalid

if TYPE_CHECKING:
    from model.multiview.capture_session import CaptureSession, FrameUpdate
    from model.multiview.evidence import FrameEvidence
    from model.two_view.epipolar import PairGeometry
    from model.two_view.features import ImageFeatures

log = logging.getLogger("aden.geometry")
Intrinsics = tuple[float, float, float, float]  # fx, fy, cx, cy in pixels of the photo as displayed
# A focal length's bounds, as multiples of the photo's longer side: fields of view across it of about 169 degrees
# (0.05) down to 0.6 degrees (100). Beyond either, the pinhole's rays are numerically meaningless for the matching.
MIN_FOCAL_SIDES = 0.05
MAX_FOCAL_SIDES = 100.0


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


def _fov_deg(focal_sides: float) -> float:
    """The field of view across the longer side of a focal length of `focal_sides` times that side."""
    return math.degrees(2.0 * math.atan(0.5 / focal_sides))


def check_intrinsics(intrinsics: Intrinsics, width: int, height: int, index: int) -> None:
    """INVALID_ARGUMENT unless the client's (fx, fy, cx, cy) fit a `width` x `height` photo (as displayed): finite,
    each focal length within MIN_FOCAL_SIDES..MAX_FOCAL_SIDES times the longer side, the principal point inside
    the photo. The message says what is allowed for this photo."""
    fx, fy, cx, cy = intrinsics
    longer = max(width, height)
    low, high = MIN_FOCAL_SIDES * longer, MAX_FOCAL_SIDES * longer
    problems = []
    if not all(math.isfinite(v) for v in intrinsics):
        problems.append("every number must be finite")
    else:
        if not (low <= fx <= high and low <= fy <= high):
            problems.append(
                f"fx and fy must be between {MIN_FOCAL_SIDES:g} and {MAX_FOCAL_SIDES:g} times the longer side "
                f"({low:g} to {high:g} px here: fields of view of about {_fov_deg(MIN_FOCAL_SIDES):.0f} down to "
                f"{_fov_deg(MAX_FOCAL_SIDES):.1f} degrees across it)"
            )
        if not (0 <= cx <= width and 0 <= cy <= height):
            problems.append(f"the principal point must lie inside the photo (0 <= cx <= {width}, 0 <= cy <= {height})")
    if problems:
        raise invalid(
            f"image {index} has intrinsics fx={fx:g}, fy={fy:g}, cx={cx:g}, cy={cy:g}, which do not fit its "
            f"{width} x {height} pixels (as displayed): {'; '.join(problems)}. Give its camera's intrinsics in "
            "those pixels, or leave them out"
        )


def session_features(data: bytes, max_pixels: int, index: int, intrinsics: Intrinsics | None = None) -> ImageFeatures:
    """A capture session's frame (or a photo of the every-pair geometry) -> its SIFT features at the session's
    bounds (model/two_view/settings.py). `intrinsics`: the client's (fx, fy, cx, cy) in pixels of the photo as
    displayed (INVALID_ARGUMENT when they do not fit it), else EXIF's focal length or the assumed field of view."""
    _opencv_single_threaded()
    from model.two_view.features import sift_features

    grey, focal_35mm, (width, height) = decode_grey_sized(data, SESSION_FEATURE_MAX_SIDE, max_pixels, index)
    if intrinsics is not None:
        check_intrinsics(intrinsics, width, height, index)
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


def _failure(error: BaseException) -> str:
    """What failed, in words for a status message (the traceback goes to the log)."""
    return f"{type(error).__name__} in the geometry"


def no_features() -> ImageFeatures:
    """A photo whose features could not be found: no keypoints, so no pair of it is trusted."""
    from model.two_view.features import ImageFeatures

    return ImageFeatures(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.eye(3))


def features_or_none(
    data: bytes, max_pixels: int, index: int, intrinsics: Intrinsics | None = None
) -> tuple[ImageFeatures, str | None]:
    """session_features and None; where OpenCV or numpy fails on the photo, no features and what failed (logged),
    so that the photo is answered by the model alone. A ServiceError (a bad photo, bad intrinsics) is raised."""
    try:
        return session_features(data, max_pixels, index, intrinsics), None
    except ServiceError:
        raise
    except Exception as error:
        log.warning("the features of image %d failed: answered by the model alone", index, exc_info=True)
        return no_features(), _failure(error)


def add_or_skip(session: CaptureSession, features: ImageFeatures) -> tuple[FrameUpdate, str | None]:
    """session.add(features) and None; where the matching or the averaging fails (poselib, scipy, numpy), the
    session as it was before with the frame added without features (so it keeps its index, unmatched), and what
    failed (logged). The next frames are matched as if this one had no texture."""
    saved = _snapshot(session)
    try:
        return session.add(features), None
    except Exception as error:
        frame = len(saved["graph"].frames)
        log.warning("the matching of frame %d failed: answered by the model alone", frame, exc_info=True)
        _restore(session, saved)
        return session.add(no_features()), _failure(error)


def _copied(value: Any) -> Any:
    """A container add() may change in place, copied (its items are not: features and pairs are never changed)."""
    if isinstance(value, list | dict | np.ndarray):
        return copy.copy(value)
    return value


def _snapshot(session: CaptureSession) -> dict[str, Any]:
    """The session's state before an add: its own attributes, and its graph's fields with their containers copied
    (a few hundred references: nothing as large as the features is copied)."""
    graph = copy.copy(session.graph)
    for field in fields(graph):
        setattr(graph, field.name, _copied(getattr(graph, field.name)))
    return {**vars(session), "graph": graph}


def _restore(session: CaptureSession, saved: dict[str, Any]) -> None:
    vars(session).update(saved)

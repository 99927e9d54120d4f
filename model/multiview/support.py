"""What backs a frame's averaged rotation, apart from the matching itself (so that the service reads it without
OpenCV, poselib or scipy: the answer for a frame is built in the server's process, the matching in the serve extra)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FrameSupport:
    """What backs frame i's averaged rotation: the trusted pairs it is in whose residual under the solution is
    within the averaging's INLIER_RESIDUAL_DEG, and the inliers of those pairs."""

    pairs: int = 0
    inliers: int = 0

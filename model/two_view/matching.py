"""Matches between two photos' descriptors: nearest neighbours that pass Lowe's ratio test."""

from __future__ import annotations

import cv2
import numpy as np

from model.two_view.features import ImageFeatures

RATIO = 0.8  # Lowe's ratio: the nearest neighbour must be clearly nearer than the second


def ratio_matches(a: ImageFeatures, b: ImageFeatures, ratio: float = RATIO) -> np.ndarray:
    """(M, 2) int indices (into a's points, into b's points) of the matches that pass the ratio test and are
    mutual (b's point also picks a's as its nearest), so each point is used at most once."""
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    forward = matcher.knnMatch(a.descriptors, b.descriptors, k=2)
    backward = matcher.match(b.descriptors, a.descriptors)
    back = np.array([m.trainIdx for m in backward], dtype=np.int64)
    pairs = [
        (m.queryIdx, m.trainIdx)
        for m, n in (p for p in forward if len(p) == 2)
        if m.distance < ratio * n.distance and back[m.trainIdx] == m.queryIdx
    ]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)

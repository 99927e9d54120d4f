"""SIFT keypoints and descriptors of one photo, at a bounded resolution."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from model.two_view.settings import FEATURE_MAX_SIDE, MAX_FEATURES

SIFT_CONTRAST_THRESHOLD = 0.04  # OpenCV's default


@dataclass(frozen=True)
class ImageFeatures:
    """Keypoints of one photo: points (K, 2) float64 in pixels of the full photo, descriptors (K, 128) float32,
    and the photo's pixel intrinsics K (3, 3)."""

    points: np.ndarray
    descriptors: np.ndarray
    intrinsics: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB or (H, W) uint8 -> (H, W) uint8 grey."""
    if image.ndim == 2:
        return np.ascontiguousarray(image, dtype=np.uint8)
    return cv2.cvtColor(np.ascontiguousarray(image, dtype=np.uint8), cv2.COLOR_RGB2GRAY)


def sift_features(
    image: np.ndarray,
    intrinsics: np.ndarray,
    max_side: int = FEATURE_MAX_SIDE,
    max_features: int = MAX_FEATURES,
    contrast_threshold: float = SIFT_CONTRAST_THRESHOLD,
) -> ImageFeatures:
    """SIFT on `image` (RGB or grey uint8) shrunk to at most `max_side` pixels on its long side; the points are
    given back in the full photo's pixels, so `intrinsics` (the full photo's K) applies to them."""
    gray = to_gray(image)
    scale = min(1.0, max_side / max(gray.shape))
    if scale < 1.0:
        size = (max(1, round(gray.shape[1] * scale)), max(1, round(gray.shape[0] * scale)))
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    sift = cv2.SIFT_create(nfeatures=max_features, contrastThreshold=contrast_threshold)
    keypoints, descriptors = sift.detectAndCompute(gray, None)
    if descriptors is None or not keypoints:
        return ImageFeatures(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.asarray(intrinsics, np.float64))
    # OpenCV's keypoint is at pixel-centre coordinates of the shrunk image; map them back to the full photo.
    points = (np.array([kp.pt for kp in keypoints], dtype=np.float64) + 0.5) / scale - 0.5
    return ImageFeatures(points, descriptors.astype(np.float32), np.asarray(intrinsics, np.float64))

"""Matches between two photos' descriptors: nearest neighbours that pass Lowe's ratio test."""

from __future__ import annotations

import numpy as np
import torch

from model.two_view.features import ImageFeatures

RATIO = 0.8  # Lowe's ratio: the nearest neighbour must be clearly nearer than the second


def ratio_matches(a: ImageFeatures, b: ImageFeatures, ratio: float = RATIO) -> np.ndarray:
    """(M, 2) int indices (into a's points, into b's points) of the matches that pass the ratio test and are
    mutual (b's point also picks a's as its nearest), so each point is used at most once.

    Brute force, as OpenCV's BFMatcher does it, but all distances at once from one matrix product
    (|x|^2 + |y|^2 - 2 x.y): 13.6 against 47 ms for two photos of ~880 SIFT features, in one thread (measured).
    torch's product, not numpy's: numpy's BLAS starts its own thread pool beside the model's (in a decode
    thread torch runs single-threaded, service/decode_threads.py)."""
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    x, y = torch.from_numpy(a.descriptors), torch.from_numpy(b.descriptors)
    squared = torch.addmm((x * x).sum(1)[:, None], x, y.T, alpha=-2.0).add_((y * y).sum(1)[None, :]).clamp_(min=0.0)
    nearest, index = squared.topk(2, dim=1, largest=False)  # each of a's two nearest in b, nearest first
    back = squared.argmin(dim=0)  # each of b's nearest in a
    rows = torch.arange(len(a))
    # d1 < ratio d2 on the squared distances: no square root of the whole matrix.
    keep = (nearest[:, 0] < ratio**2 * nearest[:, 1]) & (back[index[:, 0]] == rows)
    return torch.stack([rows[keep], index[keep, 0]], dim=1).numpy().astype(np.int64)

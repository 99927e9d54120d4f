"""`aden evaluate --geometry`: the matches of a sequence's photos, computed once, and accuracy by the angle
between the views (issue 18's buckets)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from model.evaluation.metrics import accuracy

GAP_BUCKETS = ((0, 30), (30, 60), (60, 90), (90, 180))


class SequenceMatches:  # OpenCV, poselib and scipy are imported with it (geometry on or only)
    """Features of a sequence's full photos (their annotated intrinsics) and the pairs between them, each computed
    at most once (the 35 sets of N = 2..8 share their frames), at the served bounds and with the served solver
    (service/geometry.py: session_features' SIFT, poselib, no homography rule)."""

    def __init__(self, root: Path, whole: dict) -> None:
        from model.multiview import evidence
        from model.multiview.view_graph import NO_HOMOGRAPHY_RULE
        from model.two_view import features, relative_pose, settings

        self._evidence = evidence.set_evidence
        self._fit = lambda a, b: relative_pose.poselib_pair(a, b, max_homography_ratio=NO_HOMOGRAPHY_RULE)
        self._bounds = {
            "max_side": settings.SESSION_FEATURE_MAX_SIDE,
            "max_features": settings.SESSION_MAX_FEATURES,
            "contrast_threshold": settings.SESSION_CONTRAST_THRESHOLD,
        }
        self._sift = features.sift_features
        self.root, self.whole = root, whole
        self._features: dict[int, object] = {}
        self._pairs: dict[tuple[int, int], object] = {}

    def features(self, slot: int):
        if slot not in self._features:
            with Image.open(self.root / self.whole["image_paths"][slot]) as image:
                pixels = np.asarray(image.convert("L"))
            k = self.whole["intrinsics"][slot].double().numpy()
            self._features[slot] = self._sift(pixels, k, **self._bounds)
        return self._features[slot]

    def pair(self, a: int, b: int):
        """The pair (slot a, slot b), fitted once for either order (the other order is its inverse)."""
        key = (min(a, b), max(a, b))
        if key not in self._pairs:
            self._pairs[key] = self._fit(self.features(key[0]), self.features(key[1]))
        pair = self._pairs[key]
        return pair if a < b else pair.inverted()

    def to_reference(self, ids: Sequence[int], n_max: int) -> list:
        """The pairs (image 1, image i) of a set, None for image 1 and the padding up to n_max."""
        return [None] + [self.pair(ids[0], i) for i in ids[1:]] + [None] * (n_max - len(ids))

    def evidence(self, ids: Sequence[int], n_max: int) -> list:
        """Each image's FrameEvidence from every pair of the set (None for image 1, the unreached and the padding)."""
        pairs = {(p, q): self.pair(ids[p], ids[q]) for p in range(len(ids)) for q in range(p + 1, len(ids))}
        return self._evidence(len(ids), pairs) + [None] * (n_max - len(ids))


def by_gap(rotation_errors: torch.Tensor, gaps: torch.Tensor) -> dict[str, dict]:
    """{bucket: {"pairs", "rot_acc@15", "rot_acc@30"}} of pairwise errors by the true angle between the views."""
    out = {}
    for low, high in GAP_BUCKETS:
        keep = (gaps >= low) & ((gaps < high) | (high == 180))
        if keep.any():
            errors = rotation_errors[keep]
            out[f"{low}-{high}"] = {
                "pairs": int(keep.sum()),
                "rot_acc@15": accuracy(errors, 15),
                "rot_acc@30": accuracy(errors, 30),
            }
    return out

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


class SequenceMatches:  # OpenCV is imported with it (geometry on or only)
    """Features of a sequence's full photos (their annotated intrinsics) and the pairs between them, each computed
    at most once: the 35 sets of N = 2..8 share their frames."""

    def __init__(self, root: Path, whole: dict) -> None:
        from model.two_view import epipolar, features

        self._epipolar, self._sift = epipolar, features.sift_features
        self.root, self.whole = root, whole
        self._features: dict[int, object] = {}
        self._pairs: dict[tuple[int, int], object] = {}

    def features(self, slot: int):
        if slot not in self._features:
            with Image.open(self.root / self.whole["image_paths"][slot]) as image:
                pixels = np.asarray(image.convert("RGB"))
            self._features[slot] = self._sift(pixels, self.whole["intrinsics"][slot].double().numpy())
        return self._features[slot]

    def pair(self, a: int, b: int):
        if (a, b) not in self._pairs:
            self._pairs[(a, b)] = self._epipolar.pair_geometry(self.features(a), self.features(b))
        return self._pairs[(a, b)]

    def to_reference(self, ids: Sequence[int], n_max: int) -> list:
        """The pairs (image 1, image i) of a set, None for image 1 and the padding up to n_max."""
        return [None] + [self.pair(ids[0], i) for i in ids[1:]] + [None] * (n_max - len(ids))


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

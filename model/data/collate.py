"""Batching sets of different sizes N (2..10) with a padding mask."""

from __future__ import annotations

from collections.abc import Sequence

import torch

# How padding slots are filled, per key: identity for rotation-like matrices (so padded poses stay valid
# rotations), -1 for indices, zeros for everything else.
_IDENTITY_KEYS = ("rotations", "intrinsics")
_MINUS_ONE_KEYS = ("frame_numbers", "frame_indices")


def collate_sets(sets: Sequence[dict]) -> dict:
    """Stacks per-set dicts into a batch padded to the largest N.

    Every tensor whose first dimension is that set's N ("images" (N, 3, S, S), "crop_params" (N, 3),
    "rotations" (N, 3, 3), "translations" (N, 3), ...) becomes (B, Nmax, ...); padding images and
    other tensors are zeros, padding rotations identity. Adds "mask" (B, Nmax) bool, True = a real
    image. Other values (category, sequence, order, image_paths) become lists of length B.
    """
    if not sets:
        raise ValueError("collate_sets needs at least one set")
    sizes = [len(s["images"]) for s in sets]
    n_max = max(sizes)
    batch: dict = {}
    for key, first in sets[0].items():
        per_image = (
            isinstance(first, torch.Tensor)
            and first.ndim >= 1
            and all(isinstance(s[key], torch.Tensor) and s[key].shape[0] == n for s, n in zip(sets, sizes, strict=True))
        )
        if not per_image:
            batch[key] = [s[key] for s in sets]
            continue
        shape = (len(sets), n_max, *first.shape[1:])
        if key in _IDENTITY_KEYS and first.shape[-2:] == (3, 3):
            out = torch.eye(3, dtype=first.dtype).expand(shape).clone()
        elif key in _MINUS_ONE_KEYS:
            out = torch.full(shape, -1, dtype=first.dtype)
        else:
            out = torch.zeros(shape, dtype=first.dtype)
        for b, (s, n) in enumerate(zip(sets, sizes, strict=True)):
            out[b, :n] = s[key]
        batch[key] = out
    mask = torch.zeros(len(sets), n_max, dtype=torch.bool)
    for b, n in enumerate(sizes):
        mask[b, :n] = True
    batch["mask"] = mask
    return batch

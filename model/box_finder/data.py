"""The box finder's training data: whole photos and their object masks, squashed, from any CO3D v2 root.

Every rendered frame comes with its object's mask, so the finder's labels are free. A split is read once into
uint8 arrays at PREP_SIZE (a little above the network's input, so that crops and zooms still have pixels to
spare), and cached as one safetensors file: the training loop then augments on the fly in torch, batched.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from model.data.co3d import build_index, load_mask
from model.data.co3d_format import list_categories
from model.photo_crop import to_rgb

PREP_SIZE = 128


@dataclass
class MaskedPhotos:
    """photos (N, S, S, 3) uint8, masks (N, S, S) uint8 (255 = object), boxes (N, 4) float: the mask box in the
    original photo's pixels, sizes (N, 2) int: its (width, height)."""

    photos: torch.Tensor
    masks: torch.Tensor
    boxes: torch.Tensor
    sizes: torch.Tensor

    def __len__(self) -> int:
        return len(self.photos)


def read_split(root: Path, split: str, frames_per_sequence: int) -> MaskedPhotos:
    """`frames_per_sequence` frames of every sequence of `split` (evenly spaced along each sequence)."""
    photos, masks, boxes, sizes = [], [], [], []
    for category in list_categories(root):
        for entry in build_index(root, category, split, min_frames=1):
            picks = np.linspace(0, len(entry.frames) - 1, frames_per_sequence).round().astype(int)
            for i in sorted(set(picks.tolist())):
                frame = entry.frames[i]
                with Image.open(root / frame.image_path) as image:
                    rgb = to_rgb(image)
                    width, height = rgb.size
                    photos.append(np.asarray(rgb.resize((PREP_SIZE, PREP_SIZE), Image.Resampling.BILINEAR)))
                mask = Image.fromarray((load_mask(root / frame.mask_path) * 255).astype(np.uint8))
                masks.append(np.asarray(mask.resize((PREP_SIZE, PREP_SIZE), Image.Resampling.BILINEAR)))
                boxes.append(frame.bbox)
                sizes.append((width, height))
    if not photos:
        raise ValueError(f"no frames with masks in split {split!r} of {root}")
    return MaskedPhotos(
        torch.from_numpy(np.stack(photos)),
        torch.from_numpy(np.stack(masks)),
        torch.tensor(boxes, dtype=torch.float32),
        torch.tensor(sizes, dtype=torch.int64),
    )


def cached_split(root: Path, split: str, frames_per_sequence: int, cache: Path | None) -> MaskedPhotos:
    """read_split, kept in `cache` (a .safetensors file) when one is named."""
    from safetensors.torch import load_file, save_file

    if cache is not None and cache.is_file():
        return MaskedPhotos(**load_file(str(cache)))
    data = read_split(root, split, frames_per_sequence)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        save_file(vars(data), str(cache))
    return data

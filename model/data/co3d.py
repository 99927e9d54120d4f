"""CO3D v2 multi-view sets as RelPose++ reads them (shared/reference/protocol.md).

Index (per category, once): keep sequences with `viewpoint_quality_score > 0.5` that appear in the
requested split of `set_lists_fewview_dev.json`; a frame's box is its mask > 0.4 (xyxy, +1 on the max
corner) and frames with an empty mask are dropped; sequences with absurd translations (|T| > 1e5,
RelPose++'s sum(T) > 1e5 included) or non-rotations (det R outside [0.99, 1.01], RayDiffusion's check) are
dropped, as are those with fewer frames than a set needs.

Item: N frames of one sequence, each cropped to a square around its box (training: scale U(1.1, 1.2),
centre shift U(-0.07, 0.07) x box side; evaluation: scale 1.15), resized to the model's input size and
ImageNet-normalised (model/preprocess.py); cameras in the project's OpenCV convention, normalised by
model/data/cameras.py (R_1 = I, object-centric translation, |c_1| = 1, t_1 ~ [0, 0, 1]).

Evaluation uses the protocol's fixed orderings: 5 random permutations per sequence, a set of size N
being the first N frames of each (RelPose++'s precomputed orders are not downloadable here, so they
are drawn from a seeded generator; `load_orders` reads RelPose++'s JSON files when a user has them).
"""

from __future__ import annotations

import json
import zlib
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np
import torch
from PIL import Image
from torch.utils.data import Dataset

from model.data.cameras import normalize_cameras
from model.data.co3d_format import SPLITS, list_categories, opencv_camera, read_category
from model.photo_crop import Box, BoxFinding, crop_upright, load_upright
from model.preprocess import (
    EVAL_CROP_SCALE,
    crop_and_resize,
    crop_parameters,
    jitter_box,
    normalize_pixels,
    square_box,
)

MIN_QUALITY = 0.5
MASK_THRESHOLD = 0.4
MAX_ABS_TRANSLATION = 1e5
TRAIN_SCALE_RANGE = (1.1, 1.2)
TRAIN_SHIFT_RANGE = (-0.07, 0.07)
NUM_TEST_ORDERS = 5


@dataclass(frozen=True)
class Frame:
    """One usable frame: paths relative to the dataset root, its mask's box and its CO3D viewpoint."""

    frame_number: int
    image_path: str
    mask_path: str
    bbox: tuple[int, int, int, int]  # xyxy in pixels of the full image
    viewpoint: dict


@dataclass(frozen=True)
class SequenceEntry:
    """A sequence that passed the filters, its frames in set-list order."""

    category: str
    name: str
    frames: tuple[Frame, ...]
    # The object's symmetry record (model/data/symmetry.py, axis in the world frame of the annotations):
    # written by `aden render` since data v2; None for older renders and real CO3D, which lack it.
    symmetry: dict | None = None


def load_mask(path: str | Path) -> np.ndarray:
    """A CO3D mask PNG -> (H, W) float32 in [0, 1] (as matplotlib's imread, which RelPose++ uses, scales it)."""
    with Image.open(path) as img:
        if img.mode == "1":
            return np.asarray(img, dtype=np.float32)
        if img.mode in ("I;16", "I;16B", "I;16L"):
            return np.asarray(img, dtype=np.float32) / 65535.0
        return np.asarray(img.convert("L"), dtype=np.float32) / 255.0


def mask_to_bbox(mask: np.ndarray, threshold: float = MASK_THRESHOLD) -> tuple[int, int, int, int] | None:
    """RelPose++'s box of a (H, W) mask in [0, 1]: xyxy of the pixels > threshold, max corner + 1; None if empty."""
    inside = mask > threshold
    if not inside.any():
        return None
    rows = np.flatnonzero(inside.any(axis=1))
    cols = np.flatnonzero(inside.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def _valid_camera(viewpoint: dict) -> bool:
    t = np.asarray(viewpoint["T"], dtype=np.float64)
    if not np.all(np.isfinite(t)) or t.sum() > MAX_ABS_TRANSLATION or np.abs(t).max() > MAX_ABS_TRANSLATION:
        return False
    det = np.linalg.det(np.asarray(viewpoint["R"], dtype=np.float64))
    return 0.99 <= det <= 1.01


def build_index(
    root: str | Path,
    category: str,
    split: str,
    min_frames: int = 2,
    min_quality: float = MIN_QUALITY,
    bbox_cache: str | Path | None = None,
) -> list[SequenceEntry]:
    """The sequences of one category and split that pass RelPose++'s filters (see the module doc).

    `bbox_cache`: a JSON file (read if present, then rewritten) mapping mask paths to boxes, since
    reading every mask is the slow part of indexing a full CO3D category.
    """
    if split not in SPLITS:
        raise ValueError(f"split {split!r} unknown; choose one of {SPLITS}")
    root = Path(root)
    frames, sequences, set_list = read_category(root / category)
    good = {s["sequence_name"] for s in sequences if (s.get("viewpoint_quality_score") or 0.0) > min_quality}
    symmetry = {s["sequence_name"]: s.get("symmetry") for s in sequences}
    by_key = {(f["sequence_name"], int(f["frame_number"])): f for f in frames}
    cache: dict[str, list[int]] = {}
    cache_path = Path(bbox_cache) if bbox_cache is not None else None
    if cache_path is not None and cache_path.is_file():
        cache = json.loads(cache_path.read_text())

    kept: dict[str, list[Frame]] = {}
    bad: set[str] = set()
    for seq_name, frame_number, image_path in set_list.get(split, []):
        if seq_name not in good or seq_name in bad:
            continue
        record = by_key.get((seq_name, int(frame_number)))
        if record is None:
            raise ValueError(f"{category}: set list names frame {frame_number} of {seq_name}, absent from annotations")
        if not _valid_camera(record["viewpoint"]):
            bad.add(seq_name)  # one bad camera condemns the sequence (its SfM failed)
            continue
        mask_path = record["mask"]["path"] if record.get("mask") else None
        if mask_path is None:
            mask_path = image_path.replace("images", "masks").replace(".jpg", ".png")
        if mask_path not in cache:
            box = mask_to_bbox(load_mask(root / mask_path))
            cache[mask_path] = list(box) if box is not None else []
        box = cache[mask_path]
        if not box:
            continue  # the mask holds no object
        kept.setdefault(seq_name, []).append(
            Frame(int(frame_number), image_path, mask_path, tuple(box), record["viewpoint"])  # type: ignore[arg-type]
        )
    if cache_path is not None:
        cache_path.parent.mkdir(parents=True, exist_ok=True)
        cache_path.write_text(json.dumps(cache))
    return [
        SequenceEntry(category, name, tuple(fs), symmetry.get(name))
        for name, fs in kept.items()
        if name not in bad and len(fs) >= min_frames
    ]


def make_test_orders(entry: SequenceEntry, num_orders: int = NUM_TEST_ORDERS, seed: int = 0) -> list[list[int]]:
    """`num_orders` fixed random permutations of the sequence's frame indices, stable across runs and machines."""
    key = zlib.crc32(f"{seed}/{entry.category}/{entry.name}".encode())
    rng = np.random.default_rng(key)
    return [rng.permutation(len(entry.frames)).tolist() for _ in range(num_orders)]


def load_orders(path_pattern: str, category: str, num_orders: int = NUM_TEST_ORDERS) -> dict[str, list[list[int]]]:
    """RelPose++'s order files, e.g. 'data/co3d_v2_random_order_{sample_num}/{category}.json' -> seq -> orders."""
    orders: dict[str, list[list[int]]] = {}
    for k in range(num_orders):
        path = Path(path_pattern.format(sample_num=k, category=category))
        for seq, order in json.loads(path.read_text()).items():
            orders.setdefault(seq, []).append([int(i) for i in order])
    return orders


Preprocess = Literal["recipe", "service"]
# The box a set's crops are drawn around (`aden evaluate --boxes`): none, the photo alone as users send it (the
# service's box finder finds the object); mask, the object's mask box (the paper's protocol); jitter, the mask box
# made sloppy as a user's tap or another detector would (model/preprocess.py jitter_box).
BoxMode = Literal["none", "mask", "jitter"]
BOX_MODES = ("none", "mask", "jitter")
# Training's crop jitter: relpose, RelPose++'s (the square scaled 1.1-1.2x the mask box, shifted up to 7 %); sloppy,
# the square drawn at the evaluation scale around a sloppy box drawn as --boxes jitter draws them (sides up to 20 %
# off, centre up to 10 %): the error of a user's tap or of the box finder, which a photos-only request crops at.
CropJitter = Literal["relpose", "sloppy"]
CROP_JITTERS = ("relpose", "sloppy")


class ServedCrop(NamedTuple):
    image: torch.Tensor  # (3, S, S), normalised
    params: torch.Tensor  # (3,) crop parameters
    size: tuple[int, int]  # the photo's (width, height)
    box: Box  # the object's box the crop is drawn around (the centred square when none was given or found)
    square: Box  # the square cropped


def served_crop(path: Path, box: Sequence[float] | None, size: int, finder: BoxFinding | None = None) -> ServedCrop:
    """The crop the service makes of this photo file and box (model/photo_crop.py: its decoding, draft mode,
    snapped square and torch resize), normalised: what `aden evaluate --preprocess service` scores. With no box
    the finder (or the centred square) places it, as in the service."""
    with Image.open(path) as image:
        width, height = image.size
        upright = load_upright(image, box, size, finder)
        pixels, params = crop_upright(upright, size)
    return ServedCrop(normalize_pixels(pixels), params, (width, height), upright.box, upright.square)


class CO3DDataset(Dataset):
    """Sets of N views of one object from a CO3D v2 root (real, or written by `aden render`).

    Training mode (`fixed_orders=False`): item i is sequence i with N random frames, N drawn from
    `num_images` when it is a (min, max) range. Evaluation mode (`fixed_orders=True`, the default for
    split "test"): item i is sequence i // 5 with the first N frames of its (i % 5)-th fixed order.
    """

    def __init__(
        self,
        root: str | Path,
        categories: Sequence[str] | None = None,
        split: str = "train",
        image_size: int = 224,
        num_images: int | tuple[int, int] = (2, 10),
        jitter: bool | None = None,
        fixed_orders: bool | None = None,
        num_orders: int = NUM_TEST_ORDERS,
        seed: int = 0,
        min_quality: float = MIN_QUALITY,
        bbox_cache_dir: str | Path | None = None,
        orders: dict[str, list[list[int]]] | None = None,
        preprocess: Preprocess = "recipe",
        boxes: BoxMode = "mask",
        finder: BoxFinding | None = None,
        crop_jitter: CropJitter = "relpose",
    ) -> None:
        self.root = Path(root)
        self.categories = list(categories) if categories else list_categories(self.root)
        if not self.categories:
            raise ValueError(f"no CO3D categories under {self.root}: expected <category>/frame_annotations.jgz")
        if isinstance(num_images, int):
            num_images = (num_images, num_images)
        n_min, n_max = num_images
        if not 1 <= n_min <= n_max:
            raise ValueError(f"num_images must satisfy 1 <= min <= max, got {num_images}")
        self.fixed_orders = split == "test" if fixed_orders is None else fixed_orders
        if self.fixed_orders and n_min != n_max:
            raise ValueError("fixed test orders need one set size: pass num_images=N")
        self.num_images = (n_min, n_max)
        self.image_size = image_size
        self.jitter = split == "train" if jitter is None else jitter
        if preprocess not in ("recipe", "service"):
            raise ValueError(f"preprocess must be 'recipe' or 'service', got {preprocess!r}")
        if preprocess == "service" and self.jitter:
            raise ValueError("the service's preprocessing has no training jitter: use it with jitter=False")
        if boxes not in BOX_MODES:
            raise ValueError(f"boxes must be one of {BOX_MODES}, got {boxes!r}")
        if boxes == "none" and preprocess != "service":
            raise ValueError("boxes='none' crops as the service does, where the box is found: use preprocess='service'")
        if boxes != "mask" and self.jitter:
            raise ValueError("training crops jitter the mask box themselves: use boxes='mask' with jitter")
        if crop_jitter not in CROP_JITTERS:
            raise ValueError(f"crop_jitter must be one of {CROP_JITTERS}, got {crop_jitter!r}")
        self.preprocess = preprocess
        self.boxes = boxes
        self.finder = finder
        self.crop_jitter = crop_jitter
        self.num_orders = num_orders
        self.split = split
        self.sequences: list[SequenceEntry] = []
        for category in self.categories:
            cache = Path(bbox_cache_dir) / f"{category}_bbox.json" if bbox_cache_dir else None
            self.sequences += build_index(self.root, category, split, n_max, min_quality, cache)
        self.orders: list[list[list[int]]] = []
        if self.fixed_orders:
            for entry in self.sequences:
                given = (orders or {}).get(entry.name)
                self.orders.append(given[:num_orders] if given else make_test_orders(entry, num_orders, seed))

    def keep_first_sequences(self, per_category: int) -> None:
        """Only the first `per_category` sequences of each category, in index order (a bounded subset)."""
        counts: Counter[str] = Counter()
        keep = []
        for i, entry in enumerate(self.sequences):
            counts[entry.category] += 1
            if counts[entry.category] <= per_category:
                keep.append(i)
        self.sequences = [self.sequences[i] for i in keep]
        if self.orders:
            self.orders = [self.orders[i] for i in keep]

    def _size_of(self, frame: Frame) -> tuple[int, int]:
        with Image.open(self.root / frame.image_path) as image:
            return image.size

    def jittered_box(self, entry: SequenceEntry, frame: Frame) -> Box:
        """The frame's mask box made sloppy, the same for every set and run (seeded by sequence and frame)."""
        rng = np.random.default_rng(zlib.crc32(f"jitter/{entry.category}/{entry.name}/{frame.frame_number}".encode()))
        return jitter_box(frame.bbox, *self._size_of(frame), rng)

    def __len__(self) -> int:
        return len(self.sequences) * (self.num_orders if self.fixed_orders else 1)

    def __getitem__(self, index: int) -> dict:
        if self.fixed_orders:
            s, k = divmod(index, self.num_orders)
            ids = self.orders[s][k][: self.num_images[0]]
            return self.get_set(s, ids, order=k)
        # Drawn from torch's generator, which DataLoader seeds per worker (numpy's would repeat across workers).
        seed = int(torch.randint(0, 2**62, ()).item())
        rng = np.random.default_rng(seed)
        entry = self.sequences[index]
        n = int(rng.integers(self.num_images[0], self.num_images[1] + 1))
        ids = rng.choice(len(entry.frames), size=n, replace=False).tolist()
        return self.get_set(index, ids, rng=rng)

    def get_set(
        self, sequence_index: int, frame_indices: Sequence[int], rng: np.random.Generator | None = None, order: int = -1
    ) -> dict:
        """The set made of frames `frame_indices` of sequence `sequence_index`. Shapes, N = len(frame_indices):

        images (N, 3, S, S) float32; crop_params (N, 3); rotations (N, 3, 3) and translations (N, 3): OpenCV
        world-to-camera relative to camera 1; intrinsics (N, 3, 3): pixel K of the full photos; crop_boxes
        (N, 4) xyxy; frame_numbers, frame_indices (N,) int64; category, sequence (str); order (int, -1 in
        training); image_paths (list of N str, relative to the root).
        """
        entry = self.sequences[sequence_index]
        if len(frame_indices) < 1:
            raise ValueError("a set needs at least one frame")
        rng = rng if rng is not None else np.random.default_rng(0)
        images, crops, boxes, rotations, translations, intrinsics, axes = [], [], [], [], [], [], []
        used_boxes, mask_boxes = [], []
        world_axis = torch.tensor(entry.symmetry["axis"], dtype=torch.float64) if entry.symmetry else None
        for i in frame_indices:
            frame = entry.frames[i]
            scale, shift = EVAL_CROP_SCALE, (0.0, 0.0)
            if self.jitter and self.crop_jitter == "relpose":
                scale = float(rng.uniform(*TRAIN_SCALE_RANGE))
                # RelPose++ shifts by a fraction of the unscaled box side; square_box's shift is of the scaled side.
                shift = tuple(float(v) / scale for v in rng.uniform(*TRAIN_SHIFT_RANGE, size=2))
            box: Box | None = tuple(float(v) for v in frame.bbox)  # type: ignore[assignment]
            if self.boxes == "none":
                box = None
            elif self.boxes == "jitter":
                box = self.jittered_box(entry, frame)
            elif self.jitter and self.crop_jitter == "sloppy":
                box = jitter_box(frame.bbox, *self._size_of(frame), rng)
            if self.preprocess == "service":
                crop, params, (w, h), used, square = served_crop(
                    self.root / frame.image_path, box, self.image_size, self.finder
                )
            else:
                assert box is not None
                square = square_box(box, scale=scale, shift=shift)
                with Image.open(self.root / frame.image_path) as img:
                    image = img.convert("RGB")
                w, h = image.size
                crop, params, used = crop_and_resize(image, square, self.image_size), crop_parameters(square, w, h), box
            used_boxes.append(torch.tensor(used, dtype=torch.float32))
            mask_boxes.append(torch.tensor(frame.bbox, dtype=torch.float32))
            images.append(crop)
            crops.append(params)
            boxes.append(torch.tensor(square, dtype=torch.float32))
            r, t, k = opencv_camera(frame.viewpoint, (h, w))
            rotations.append(r)
            translations.append(t)
            intrinsics.append(k)
            axes.append(r @ world_axis if world_axis is not None else torch.zeros(3, dtype=torch.float64))
        r_all, t_all = torch.stack(rotations), torch.stack(translations)
        if len(frame_indices) > 1:
            r_all, t_all, _, _ = normalize_cameras(r_all, t_all)
        else:
            r_all, t_all = torch.eye(3, dtype=r_all.dtype)[None], torch.tensor([[0.0, 0.0, 1.0]], dtype=t_all.dtype)
        return {
            "images": torch.stack(images),
            "crop_params": torch.stack(crops),
            "rotations": r_all.float(),
            "translations": t_all.float(),
            "intrinsics": torch.stack(intrinsics).float(),
            "crop_boxes": torch.stack(boxes),
            "object_boxes": torch.stack(used_boxes),
            "mask_boxes": torch.stack(mask_boxes),
            "frame_numbers": torch.tensor([entry.frames[i].frame_number for i in frame_indices], dtype=torch.int64),
            "frame_indices": torch.tensor(list(frame_indices), dtype=torch.int64),
            "category": entry.category,
            "sequence": entry.name,
            "order": order,
            "image_paths": [entry.frames[i].image_path for i in frame_indices],
            "symmetry": entry.symmetry,
            "symmetry_axes": torch.stack(axes).float(),
        }

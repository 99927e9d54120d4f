"""Cached backbone stems: the CPU training recipe of the shipped model.

With the backbone's BatchNorm frozen (it always is, model/backbones) and its first k blocks frozen too,
their output for a given crop never changes during training. So each training frame is cropped
`num_variants` times (variant 0 the evaluation crop, the others RelPose++'s training jitter), the k
frozen blocks run once per crop, and training reads those maps: per step only the last blocks, the
transformer and the heads run, forward and backward. The model trained this way is an ordinary ADen
whose first k backbone blocks are the ImageNet ones; inference runs it end to end on photos.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from model.aden import ADen
from model.data.co3d import CO3DDataset

FORMAT = "aden-stem-cache/1"


@dataclass
class StemCache:
    maps: torch.Tensor  # (V, F, C, h, w) float16: stem output of variant v of frame f
    crop_params: torch.Tensor  # (V, F, 3)
    rotations: torch.Tensor  # (F, 3, 3) float64, one consistent world per sequence (normalised later per set)
    translations: torch.Tensor  # (F, 3)
    sequence_ranges: list[tuple[int, int]]  # frames [lo, hi) of each sequence
    sequence_names: list[str]
    categories: list[str]  # per sequence
    stem_blocks: int
    image_size: int

    @property
    def num_variants(self) -> int:
        return self.maps.shape[0]

    def save(self, path: str | Path) -> None:
        meta = {
            "format": FORMAT,
            "sequence_ranges": json.dumps(self.sequence_ranges),
            "sequence_names": json.dumps(self.sequence_names),
            "categories": json.dumps(self.categories),
            "stem_blocks": str(self.stem_blocks),
            "image_size": str(self.image_size),
        }
        tensors = {
            "maps": self.maps,
            "crop_params": self.crop_params,
            "rotations": self.rotations,
            "translations": self.translations,
        }
        save_file({k: v.contiguous() for k, v in tensors.items()}, str(path), metadata=meta)

    @classmethod
    def load(cls, path: str | Path) -> StemCache:
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as handle:
            meta = handle.metadata()
        if meta.get("format") != FORMAT:
            raise ValueError(f"{path} is not a stem cache ({FORMAT})")
        t = load_file(str(path))
        return cls(
            t["maps"],
            t["crop_params"],
            t["rotations"],
            t["translations"],
            [tuple(r) for r in json.loads(meta["sequence_ranges"])],
            json.loads(meta["sequence_names"]),
            json.loads(meta["categories"]),
            int(meta["stem_blocks"]),
            int(meta["image_size"]),
        )


class _SequenceVariants(Dataset):
    """Item (s, v): every frame of sequence s, cropped as variant v (0: evaluation crop unless `jitter_all`, else
    jittered as the dataset's crop_jitter says)."""

    def __init__(self, dataset: CO3DDataset, num_variants: int, seed: int, jitter_all: bool = False) -> None:
        self.dataset, self.num_variants, self.seed, self.jitter_all = dataset, num_variants, seed, jitter_all

    def __len__(self) -> int:
        return len(self.dataset.sequences) * self.num_variants

    def __getitem__(self, index: int) -> tuple[int, int, dict]:
        s, v = divmod(index, self.num_variants)
        self.dataset.jitter = self.jitter_all or v > 0
        frames = range(len(self.dataset.sequences[s].frames))
        return s, v, self.dataset.get_set(s, list(frames), rng=np.random.default_rng([self.seed, s, v]))


@torch.no_grad()  # not inference_mode: the maps are filled in place and read by autograd later
def build_stem_cache(
    dataset: CO3DDataset,
    model: ADen,
    stem_blocks: int,
    num_variants: int,
    seed: int = 0,
    workers: int = 1,
    jitter_all: bool = False,
) -> StemCache:
    """Runs the first `stem_blocks` backbone blocks of `model` on `num_variants` crops of every frame (with
    `jitter_all`, variant 0 is jittered too: one jittered crop a frame costs what the evaluation crop does)."""
    if not hasattr(model.backbone, "stem"):
        raise ValueError(f"backbone {model.config.backbone!r} has no cacheable stem; train end to end instead")
    model.eval()
    # channels_last: measured 1.9x faster than NCHW for this stem on 2 cores, with identical results.
    model.backbone.to(memory_format=torch.channels_last)
    frames = sum(len(sequence.frames) for sequence in dataset.sequences)
    # Filled in place: the whole data-v2 training split's maps are gigabytes, and a list of them stacked at the
    # end would need twice that at once.
    maps: torch.Tensor | None = None
    crops = torch.zeros(num_variants, frames, 3)
    ranges, names, categories, rotations, translations = [], [], [], [], []
    starts: dict[int, int] = {}
    loader = DataLoader(
        _SequenceVariants(dataset, num_variants, seed, jitter_all), batch_size=None, num_workers=workers, shuffle=False
    )
    for s, v, item in tqdm(loader, desc="stem cache", unit="crop-set", dynamic_ncols=True):
        crops_cl = item["images"].contiguous(memory_format=torch.channels_last)
        stem = model.backbone.stem(crops_cl, stem_blocks).half()
        if maps is None:
            maps = torch.empty(num_variants, frames, *stem.shape[1:], dtype=torch.float16)
        if s not in starts:  # variants of a sequence come in order, variant 0 first
            starts[s] = ranges[-1][1] if ranges else 0
            n = len(item["images"])
            ranges.append((starts[s], starts[s] + n))
            names.append(item["sequence"])
            categories.append(item["category"])
            rotations.append(item["rotations"].double())
            translations.append(item["translations"].double())
        lo = starts[s]
        maps[v, lo : lo + len(stem)] = stem
        crops[v, lo : lo + len(stem)] = item["crop_params"]
    if maps is None:
        raise ValueError("no frames to cache")
    return StemCache(
        maps,
        crops,
        torch.cat(rotations),
        torch.cat(translations),
        ranges,
        names,
        categories,
        stem_blocks,
        dataset.image_size,
    )


@torch.inference_mode()
def cached_features(
    model: ADen, cache: StemCache, chunk: int = 256, max_crops: int = 8192, matcher: StemCache | None = None
) -> torch.Tensor:
    """Backbone features of up to `max_crops` cached crops spread evenly over the cache (enough for per-channel
    statistics; all of a large cache's patches would not fit in memory): the rest of the backbone on the stem maps,
    with the same crops' cached matcher maps where the model has a matcher."""
    was_training = model.training
    model.eval()
    crops = cache.maps.shape[0] * cache.maps.shape[1]
    chosen = torch.linspace(0, crops - 1, min(max_crops, crops)).long()
    maps = cache.maps.flatten(0, 1)[chosen].split(chunk)
    if matcher is None:
        features = torch.cat([model.backbone(part.float(), cache.stem_blocks) for part in maps])
    else:
        extras = matcher.maps.flatten(0, 1)[chosen].split(chunk)
        parts = zip(maps, extras, strict=True)
        features = torch.cat([model.backbone(part.float(), cache.stem_blocks, extra.float()) for part, extra in parts])
    model.train(was_training)
    return features


@torch.inference_mode()
def image_features(model: ADen, dataset: CO3DDataset, max_sequences: int = 200) -> torch.Tensor:
    """Backbone features of the frames of up to `max_sequences` sequences (training crops as they are drawn)."""
    was_training = model.training
    model.eval()
    features = []
    for s in range(min(max_sequences, len(dataset.sequences))):
        item = dataset.get_set(s, list(range(len(dataset.sequences[s].frames))), rng=np.random.default_rng(s))
        features.append(model.backbone(item["images"]))
    model.train(was_training)
    return torch.cat(features)


def cache_pca(cache: StemCache, channels: int, seed: int = 0, frames: int = 2000) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean (C,), basis (C, channels)): the PCA of the patches of `frames` random evaluation crops of `cache`
    (ModelConfig.pca_channels' projection, model/backbones: fit_pca_projection)."""
    from model.backbones import pca_basis

    gen = torch.Generator().manual_seed(seed)
    chosen = cache.maps[0][torch.randperm(cache.maps.shape[1], generator=gen)[:frames]].float()
    return pca_basis(chosen.permute(0, 2, 3, 1).reshape(-1, chosen.shape[1]), channels)

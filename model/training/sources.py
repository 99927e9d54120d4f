"""Where training batches come from. Each yields dicts of (B, N, ...) tensors with one N per batch.

The paper draws a random N in [2, 10] for each batch. Two sources:

- `ImageSetSource`: crops decoded from a CO3D v2 root every step (any preset, full fine-tuning).
- `CachedStemSource`: the frozen first blocks of the backbone run once per crop (several jittered
  crops per frame), and training runs the rest of the network on the cached maps. On 2 CPU cores this
  is what makes the shipped model trainable in hours (see model/training/feature_cache.py).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from model.data.cameras import normalize_cameras
from model.data.co3d import CO3DDataset
from model.data.collate import collate_sets
from model.training.feature_cache import StemCache


class SetSizeBatchSampler(Sampler[list[tuple[int, int]]]):
    """Batches of (sequence index, N) pairs, N drawn once per batch from [n_min, n_max]."""

    def __init__(self, num_sequences: int, batch_size: int, n_range: tuple[int, int], seed: int, rank: int = 0):
        self.num_sequences, self.batch_size, self.n_range = num_sequences, batch_size, n_range
        self.rng = np.random.default_rng([seed, rank])

    def __len__(self) -> int:
        return max(1, self.num_sequences // self.batch_size)

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        order = self.rng.permutation(self.num_sequences)
        for start in range(0, len(order) - self.batch_size + 1, self.batch_size):
            n = int(self.rng.integers(self.n_range[0], self.n_range[1] + 1))
            yield [(int(i), n) for i in order[start : start + self.batch_size]]


class _SetsOfSize(Dataset):
    """CO3DDataset indexed by (sequence, N): N random frames of that sequence, jittered crops."""

    def __init__(self, base: CO3DDataset) -> None:
        self.base = base

    def __len__(self) -> int:
        return len(self.base.sequences)

    def __getitem__(self, key: tuple[int, int]) -> dict:
        index, n = key
        rng = np.random.default_rng(int(torch.randint(0, 2**62, ()).item()))
        frames = len(self.base.sequences[index].frames)
        ids = rng.choice(frames, size=min(n, frames), replace=False).tolist()
        return self.base.get_set(index, ids, rng=rng)


class ImageSetSource:
    start_block = 0

    def __init__(self, dataset: CO3DDataset, batch_size: int, n_range, seed: int, workers: int = 2, rank: int = 0):
        self.dataset, self.batch_size, self.n_range = dataset, batch_size, n_range
        self.loader = DataLoader(
            _SetsOfSize(dataset),
            batch_sampler=SetSizeBatchSampler(len(dataset.sequences), batch_size, n_range, seed, rank),
            collate_fn=collate_sets,
            num_workers=workers,
            persistent_workers=workers > 0,
        )

    def __iter__(self) -> Iterator[dict]:
        while True:
            yield from self.loader


class CachedStemSource:
    """Batches assembled in memory from a `StemCache`: a random variant (jittered crop) per frame. With `matcher`, a
    cache of the matcher's maps of the same crops (model/backbones/matcher_maps.py), batches carry those too."""

    def __init__(
        self,
        cache: StemCache,
        batch_size: int,
        n_range: tuple[int, int],
        seed: int,
        rank: int = 0,
        matcher: StemCache | None = None,
    ):
        if matcher is not None:
            check_same_crops(cache, matcher)
        self.cache, self.batch_size, self.n_range, self.matcher = cache, batch_size, n_range, matcher
        self.start_block = cache.stem_blocks
        self.rng = np.random.default_rng([seed, rank, 1])
        eligible = [s for s, (lo, hi) in enumerate(cache.sequence_ranges) if hi - lo >= n_range[1]]
        if not eligible:
            raise ValueError(f"no cached sequence has {n_range[1]} frames; lower the maximum N")
        self.eligible = np.array(eligible)

    def __iter__(self) -> Iterator[dict]:
        while True:
            yield self.sample(int(self.rng.integers(self.n_range[0], self.n_range[1] + 1)))

    def sample(self, n: int) -> dict:
        # Distinct sequences in a batch where there are enough of them; a split smaller than the batch repeats some.
        repeat = len(self.eligible) < self.batch_size
        sequences = self.rng.choice(self.eligible, size=self.batch_size, replace=repeat)
        maps, crops, rotations, translations, matcher_maps = [], [], [], [], []
        for s in sequences:
            lo, hi = self.cache.sequence_ranges[s]
            frames = lo + self.rng.choice(hi - lo, size=n, replace=False)
            variants = self.rng.integers(0, self.cache.num_variants, size=n)
            maps.append(self.cache.maps[variants, frames].float())
            if self.matcher is not None:
                matcher_maps.append(self.matcher.maps[variants, frames].float())
            crops.append(self.cache.crop_params[variants, frames])
            r, t, _, _ = normalize_cameras(self.cache.rotations[frames], self.cache.translations[frames])
            rotations.append(r.float())
            translations.append(t.float())
        batch = {
            "images": torch.stack(maps),
            "crop_params": torch.stack(crops),
            "rotations": torch.stack(rotations),
            "translations": torch.stack(translations),
            "mask": torch.ones(self.batch_size, n, dtype=torch.bool),
        }
        if matcher_maps:
            batch["matcher_maps"] = torch.stack(matcher_maps)
        return batch


def check_same_crops(cache: StemCache, matcher: StemCache) -> None:
    """A matcher cache must hold the stem cache's crops, frame for frame and variant for variant."""
    same = (
        matcher.sequence_names == cache.sequence_names
        and matcher.sequence_ranges == cache.sequence_ranges
        and matcher.num_variants == cache.num_variants
        and torch.equal(matcher.crop_params, cache.crop_params)
    )
    if not same:
        raise ValueError("the matcher cache holds other crops than the stem cache: build both from one split")

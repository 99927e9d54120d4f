"""A stem cache of a whole data-v2 split at a size that fits: the frozen MobileNetV2's final 5x5 maps with their
1280 channels projected by PCA onto 64 (fitted on another cache's training patches), evaluation crops only. It is
the stem of 20 blocks of a model with ModelConfig.pca_channels = 64 (block 19: the projection), so `aden train
--stem-blocks 20 --cache FILE --pca-basis FILE.basis.safetensors` trains on it.

    python experiments/reduced_cache.py --data data/render-v2 --split train \
        --basis-from data/cache/v2sample_stem19x3.safetensors --out data/cache/v2_train_pca64.safetensors

The full pool's training split (173k crops) would take 11 GB as fp16 maps of 1280 channels; projected, 0.55 GB.
Used by experiments/observability_probe.py (whose spatial arm projects the same way) to ask whether more data helps.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from safetensors.torch import save_file

from model.aden import ADen
from model.backbones import fit_pca_projection
from model.config import cpu
from model.data.co3d import CO3DDataset
from model.training.feature_cache import StemCache, build_stem_cache, cache_pca

STEM_BLOCKS = 20  # MobileNetV2's 19 feature blocks and the projection


@torch.inference_mode()
def build(
    data: Path, split: str, image_size: int, mean: torch.Tensor, basis: torch.Tensor, per_category: int | None = None
) -> StemCache:
    model = ADen(cpu().model.replace(image_size=image_size, pca_channels=basis.shape[1])).eval()
    fit_pca_projection(model.backbone, mean, basis)
    dataset = CO3DDataset(data, None, split, image_size, (2, 2), jitter=False)
    if per_category is not None:  # the first sequences of each category (a bounded test set)
        dataset.keep_first_sequences(per_category)
    return build_stem_cache(dataset, model, STEM_BLOCKS, num_variants=1, seed=0, workers=1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", required=True)
    parser.add_argument("--basis-from", type=Path, required=True, help="a full stem cache (19 blocks) to fit PCA on")
    parser.add_argument("--channels", type=int, default=64)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--per-category", type=int, default=None, help="only the first K sequences of each category")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    source = StemCache.load(args.basis_from)
    mean, basis = cache_pca(source, args.channels, 0)
    image_size = source.image_size
    del source
    cache = build(args.data, args.split, image_size, mean, basis, args.per_category)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cache.save(args.out)
    save_file({"mean": mean.contiguous(), "basis": basis.contiguous()}, str(args.out.with_suffix(".basis.safetensors")))
    print(f"wrote {args.out}: {cache.maps.shape[1]} crops, {len(cache.sequence_names)} sequences")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

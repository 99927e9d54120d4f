"""Do frozen ImageNet MobileNetV2 features tell relative pose, average-pooled or kept as a map?

The probe behind ModelConfig.pooling. On the frozen trunk's stride-32 maps (a stem cache of 18 blocks,
`aden train --stem-blocks 18`), the same small regressor is trained to predict the relative rotation of two
frames of one training sequence from
- "mean": the ImageNet 1x1 conv to 1280 channels (BatchNorm frozen), average-pooled (what RelPose++'s design
  gives the transformer when the backbone is frozen), or
- "spatial": a trainable 1x1 conv to 64 channels, the 5 x 5 map flattened (ModelConfig.pooling = "spatial"),
then scored on pairs of frames of held-out test sequences (seen and unseen categories), against the
identity rotation as a floor. Writes a markdown table.

    python experiments/probe_pooling.py --cache data/cache/stem_cpu_18x3_seed0.safetensors --data data/render-v1 \\
        --markdown docs/pooling_probe.md
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import roma
import torch
from torch import nn

from model.backbones import MobileNetV2Backbone, spatial_pool
from model.config import get_preset
from model.data.co3d import CO3DDataset
from model.encodings import HarmonicEmbedding
from model.evaluation.comparison import BOX_NOTES
from model.geometry import geodesic_distance, relative_rotation
from model.hardware import provenance_line
from model.training.feature_cache import StemCache

TRUNK_BLOCKS = 18
# The test frames are cropped at the object's mask box (the evaluation crop), the training pairs are the stem
# cache's crops around the same boxes: the table says so (issue 43: every accuracy figure names its box mode).
TEST_BOXES = "mask"


class PairFrames:
    """Trunk maps (F, 320, 5, 5) with crop parameters, rotations and the frame range of each sequence."""

    def __init__(self, maps, crops, rotations, ranges, categories):
        self.maps, self.crops, self.rotations = maps, crops, rotations.double()
        self.ranges, self.categories = ranges, categories

    def sample(self, count: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        """`count` random ordered pairs of frames of one sequence: (maps i, maps j, crops, relative R, seq)."""
        sequences = rng.integers(0, len(self.ranges), count)
        lo = np.array([self.ranges[s][0] for s in sequences])
        hi = np.array([self.ranges[s][1] for s in sequences])
        i = lo + (rng.random(count) * (hi - lo)).astype(int)
        j = lo + (rng.random(count) * (hi - lo)).astype(int)
        relative = relative_rotation(self.rotations[i], self.rotations[j]).float()
        return self.maps[i], self.maps[j], torch.cat([self.crops[i], self.crops[j]], -1), relative, sequences


class PairRegressor(nn.Module):
    """Two frames' features -> one 6D rotation. "mean" features come pooled already (`mean_pooled`); "spatial"
    ones are the trunk's maps, through a trainable 1x1 conv shared by both frames."""

    def __init__(self, pooling: str, hidden: int = 512) -> None:
        super().__init__()
        config = get_preset("cpu").model.replace(pooling=pooling)
        self.pool = spatial_pool(config) if pooling == "spatial" else nn.Identity()
        width = config.feature_dim
        self.crop_encoding = HarmonicEmbedding(8)
        self.mlp = nn.Sequential(
            nn.Linear(2 * width + 2 * 48, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 6)
        )

    def features(self, maps: torch.Tensor) -> torch.Tensor:
        return self.pool(maps.float()).flatten(1)

    def forward(self, maps_i, maps_j, crops) -> torch.Tensor:
        crops = self.crop_encoding(crops.view(-1, 2, 3)).flatten(1)
        six = self.mlp(torch.cat([self.features(maps_i), self.features(maps_j), crops], -1))
        return roma.special_gramschmidt(six.view(-1, 3, 2))  # Zhou et al.'s continuous 6D parametrisation


@torch.inference_mode()
def mean_pooled(maps: torch.Tensor, trunk: MobileNetV2Backbone, chunk: int = 1024) -> torch.Tensor:
    """(F, 320, 5, 5) trunk maps -> (F, 1280): ImageNet's last 1x1 conv (BatchNorm in eval mode), averaged."""
    last = trunk.net.features[TRUNK_BLOCKS].eval()
    return torch.cat([last(maps[s : s + chunk].float()).mean(dim=(2, 3)) for s in range(0, len(maps), chunk)])


@torch.inference_mode()
def test_frames(data: Path, trunk: MobileNetV2Backbone, image_size: int) -> PairFrames:
    dataset = CO3DDataset(data, None, "test", image_size, (2, 10), jitter=False, fixed_orders=False, boxes=TEST_BOXES)
    maps, crops, rotations, ranges, categories, start = [], [], [], [], [], 0
    for index, entry in enumerate(dataset.sequences):
        item = dataset.get_set(index, list(range(len(entry.frames))))
        maps.append(trunk.stem(item["images"].contiguous(memory_format=torch.channels_last), TRUNK_BLOCKS).half())
        crops.append(item["crop_params"])
        rotations.append(item["rotations"])
        ranges.append((start, start + len(entry.frames)))
        categories.append(entry.category)
        start += len(entry.frames)
    return PairFrames(torch.cat(maps), torch.cat(crops), torch.cat(rotations), ranges, categories)


def train_frames(cache: StemCache, variant: int, features: torch.Tensor) -> PairFrames:
    return PairFrames(features, cache.crop_params[variant], cache.rotations, cache.sequence_ranges, cache.categories)


def probe(pooling, variants, test, unseen, steps, batch, seed) -> dict[str, float]:
    torch.manual_seed(seed)
    model = PairRegressor(pooling)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    rng = np.random.default_rng(seed)
    started = time.time()
    for _ in range(steps):
        maps_i, maps_j, crops, relative, _ = variants[int(rng.integers(len(variants)))].sample(batch, rng)
        loss = (model(maps_i, maps_j, crops) - relative).pow(2).sum((-1, -2)).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        maps_i, maps_j, crops, relative, sequences = test
        errors = geodesic_distance(model(maps_i, maps_j, crops), relative).rad2deg()
    return summarise(errors, unseen) | {"train seconds": time.time() - started}


def summarise(errors: torch.Tensor, unseen: torch.Tensor) -> dict[str, float]:
    out = {}
    for split, mask in (("seen", ~unseen), ("unseen", unseen)):
        out[f"{split} Acc@15"] = 100 * (errors[mask] < 15).float().mean().item()
        out[f"{split} median error (deg)"] = errors[mask].median().item()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cache", type=Path, required=True, help=f"a stem cache of {TRUNK_BLOCKS} blocks")
    parser.add_argument("--data", type=Path, required=True, help="the CO3D v2 root the cache was made from")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--batch", type=int, default=512, help="frame pairs per step")
    parser.add_argument("--test-pairs", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--markdown", type=Path, default=None)
    args = parser.parse_args()
    cache = StemCache.load(args.cache)
    if cache.stem_blocks != TRUNK_BLOCKS:
        raise SystemExit(f"error: {args.cache} caches {cache.stem_blocks} blocks; the probe needs {TRUNK_BLOCKS}")
    config = get_preset("cpu").model.replace(pooling="mean")  # keeps ImageNet's 1x1 conv to 1280
    trunk = MobileNetV2Backbone(config).eval()
    frames = test_frames(args.data, trunk, cache.image_size)
    test = frames.sample(args.test_pairs, np.random.default_rng(args.seed + 1))
    unseen_categories = set(frames.categories) - set(cache.categories)
    unseen = torch.tensor([frames.categories[s] in unseen_categories for s in test[4]])
    identity = geodesic_distance(torch.eye(3).expand_as(test[3]), test[3]).rad2deg()
    rows = {"identity rotation (floor)": summarise(identity, unseen)}
    for pooling in ("mean", "spatial"):
        if pooling == "mean":
            variants = [train_frames(cache, v, mean_pooled(cache.maps[v], trunk)) for v in range(cache.num_variants)]
            pooled_test = (mean_pooled(test[0], trunk), mean_pooled(test[1], trunk), *test[2:])
        else:
            variants = [train_frames(cache, v, cache.maps[v]) for v in range(cache.num_variants)]
            pooled_test = test
        rows[pooling] = probe(pooling, variants, pooled_test, unseen, args.steps, args.batch, args.seed)
        print(pooling, rows[pooling], flush=True)
    if args.markdown:
        args.markdown.write_text(markdown(rows, args, " ".join(sys.argv)))


def markdown(rows: dict[str, dict[str, float]], args, command: str) -> str:
    keys = list(rows["spatial"])
    lines = [
        "# Pooling probe: can frozen ImageNet MobileNetV2 features tell relative pose?",
        "",
        "Written by `experiments/probe_pooling.py`; do not edit by hand. A 3-layer regressor predicts the relative "
        "rotation of two frames of one sequence from the frozen trunk's maps, pooled two ways; "
        f"{args.steps} steps of {args.batch} training pairs, scored on {args.test_pairs} pairs of test frames "
        "(a pair may repeat a frame, so the identity rotation is right for about 1 in 24).",
        "",
        f"{BOX_NOTES[TEST_BOXES]} The training pairs are the stem cache's crops around the same boxes.",
        "",
        "| features | " + " | ".join(keys) + " |",
        "|---" * (len(keys) + 1) + "|",
    ]
    for name, row in rows.items():
        lines.append(f"| {name} | " + " | ".join(f"{row[k]:.1f}" if k in row else "-" for k in keys) + " |")
    lines += [
        "",
        provenance_line(f"python {command}"),
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()

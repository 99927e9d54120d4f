"""Are the matcher features of scripts/matcher_feature_cache.py the trained ones? A cheap check that fails if the
wheels' weights did not load. Mutual nearest neighbours (cosine) from one crop's descriptors at the centres of its
8 px cells to every position of another crop's dense map (XFeat's 1/8 map: cells; DISK's full-resolution map:
pixels), with the wheels' weights, with a randomly initialised copy of the same network, and with random positions
as chance:

- synthetic: a crop against itself rotated by 15 degrees, scaled by 0.9, darkened and noised, where the true
  position is known: the share of matches within the map's step (XFeat 8 px, DISK 2 px) of it;
- two views: neighbouring frames of a test sequence (cameras 30 degrees apart around the object), scored by the
  true cameras: the share of matches within half that (4 px, 1 px) of their epipolar line, in crop pixels.

    python scripts/matcher_feature_check.py --data data/render-v2 --sequences 8
"""

from __future__ import annotations

import argparse
import math

import torch
import torch.nn.functional as F

from model.backbones.matcher_maps import DenseDescriptors
from model.data.co3d import CO3DDataset

MATCHERS = ("disk", "xfeat")
CELL = 8
DEGREES, SCALE, DARKEN, NOISE = 15.0, 0.9, 0.6, 0.1


def positions(side: int, step: float) -> torch.Tensor:
    """(side * side, 2) crop-pixel (x, y) centres of a map's positions, row-major (pixel k spans [k, k + 1))."""
    c = (torch.arange(side) + 0.5) * step
    y, x = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([x.flatten(), y.flatten()], dim=1)


def dense_map(extractor: DenseDescriptors, crops: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, P, D) descriptors at every position of the map, (P, 2) their positions, (Q,) the positions nearest
    the 8 px cells' centres (the query side)."""
    dense = extractor.stem(crops)
    side, size = dense.shape[-1], crops.shape[-1]
    step = size / side
    pos = positions(side, step)
    query = (positions(size // CELL, CELL)[:, None] - pos[None]).norm(dim=2).argmin(1)
    return dense.flatten(2).transpose(1, 2), pos, query


def mutual_nn(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(M, 2) indices (i, j) of mutual nearest neighbours by cosine similarity."""
    sim = a @ b.T
    ab, ba = sim.argmax(1), sim.argmax(0)
    i = torch.arange(len(a))
    keep = ba[ab] == i
    return torch.stack([i[keep], ab[keep]], dim=1)


def transformed(crops: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Crops rotated and scaled about their centre, darkened and noised; the (2, 2) map of centred pixels a -> b."""
    t = math.radians(DEGREES)
    forward = SCALE * torch.tensor([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    theta = torch.cat([torch.linalg.inv(forward), torch.zeros(2, 1)], dim=1)  # output -> input, normalised coords
    grid = F.affine_grid(theta[None].expand(len(crops), 2, 3), list(crops.shape), align_corners=False)
    warped = F.grid_sample(crops, grid, align_corners=False, padding_mode="border")
    return DARKEN * warped + NOISE * torch.randn_like(warped), forward


def synthetic_share(matches: list[torch.Tensor], pa: torch.Tensor, pb: torch.Tensor, size: int, tol: float) -> float:
    """Share of matches (crop, transformed crop) within `tol` px of the truth, of those whose truth is in view."""
    _, forward = transformed(torch.zeros(1, 3, size, size))
    good = total = 0
    for m in matches:
        truth = (pa[m[:, 0]] - size / 2) @ forward.T + size / 2
        inside = ((truth > 0) & (truth < size)).all(1)
        good += int((((pb[m[:, 1]] - truth).norm(dim=1) <= tol) & inside).sum())
        total += int(inside.sum())
    return good / max(total, 1)


def epipolar_share(matches: list[torch.Tensor], pa: torch.Tensor, pb: torch.Tensor, item: dict, tol: float) -> float:
    """Share of matches[i] (frame i to frame i + 1) within `tol` crop pixels of their epipolar line."""
    size = item["images"].shape[-1]
    boxes, k, r, t = item["crop_boxes"], item["intrinsics"].double(), item["rotations"].double(), item["translations"]
    scale = (boxes[:, 2] - boxes[:, 0]) / size  # photo pixels per crop pixel
    good = 0
    for i, m in enumerate(matches):
        j = i + 1
        xa = torch.cat([pa[m[:, 0]] * scale[i] + boxes[i, :2], torch.ones(len(m), 1)], 1).double()
        xb = torch.cat([pb[m[:, 1]] * scale[j] + boxes[j, :2], torch.ones(len(m), 1)], 1).double()
        r_ab = r[j] @ r[i].T
        t_ab = t[j].double() - r_ab @ t[i].double()
        tx = torch.tensor([[0, -t_ab[2], t_ab[1]], [t_ab[2], 0, -t_ab[0]], [-t_ab[1], t_ab[0], 0]])
        fundamental = torch.linalg.inv(k[j]).T @ tx @ r_ab @ torch.linalg.inv(k[i])
        lines = xa @ fundamental.T  # epipolar lines in photo j
        dist = (lines * xb).sum(1).abs() / lines[:, :2].norm(dim=1) / float(scale[j])
        good += int((dist <= tol).sum())
    return good / max(sum(len(m) for m in matches), 1)


def random_matches(queries: int, positions: int) -> torch.Tensor:
    return torch.stack([torch.arange(queries), torch.randint(positions, (queries,))], dim=1)


def scores(kind: str, pretrained: bool | None, items: list[dict]) -> tuple[float, float]:
    """(synthetic share, two-view share) for one extractor; pretrained None: random positions (chance)."""
    extractor = DenseDescriptors(kind, grid=None, pretrained=bool(pretrained))
    synth, epi = [], []
    for item in items:
        crops = item["images"]
        size = crops.shape[-1]
        da, pos, query = dense_map(extractor, crops)
        db, _, _ = dense_map(extractor, transformed(crops)[0])
        tol = max(size / math.isqrt(len(pos)), 2.0)
        if pretrained is None:
            pairs = [random_matches(len(query), len(pos)) for _ in range(len(crops))]
            views = pairs[1:]
        else:
            pairs = [mutual_nn(a[query], b) for a, b in zip(da, db, strict=True)]
            views = [mutual_nn(da[i][query], da[i + 1]) for i in range(len(crops) - 1)]
        synth.append(synthetic_share(pairs, pos[query], pos, size, tol))
        epi.append(epipolar_share(views, pos[query], pos, item, tol / 2))
    return 100 * sum(synth) / len(synth), 100 * sum(epi) / len(epi)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--sequences", type=int, default=8, help="the first sequence of this many categories")
    parser.add_argument("--image-size", type=int, default=160)
    args = parser.parse_args()
    torch.set_num_threads(1)
    dataset = CO3DDataset(args.data, None, "test", args.image_size, (2, 2), jitter=False)
    firsts = {}
    for entry in dataset.sequences:
        firsts.setdefault(entry.category, entry)
    dataset.sequences = list(firsts.values())[: args.sequences]
    items = [dataset.get_set(s, list(range(len(e.frames)))) for s, e in enumerate(dataset.sequences)]
    names = ", ".join(e.category for e in dataset.sequences)
    print(f"{len(items)} test sequences, the first of each of {names}; {args.image_size} px crops")
    print("| features | weights | synthetic: near the truth | two views: near the epipolar line |")
    print("|---|---|---|---|")
    with torch.inference_mode():
        for kind in MATCHERS:
            for pretrained, name in ((True, "wheel"), (False, "random init"), (None, "chance (random positions)")):
                torch.manual_seed(0)
                synth, epi = scores(kind, pretrained, items)
                print(f"| {kind} | {name} | {synth:.1f} % | {epi:.1f} % |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

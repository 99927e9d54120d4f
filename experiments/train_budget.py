"""Issue 29's training budget: images a second, forward + backward, of each way of training the backbone here.

Each option is the recipe's warm-start step (pose regression, M = 1, the fusion and heads included) on synthetic
inputs of the right shape, so the figure is the model's compute alone; `--loader` adds the real data pipeline's
rate (decoding and cropping data v2's frames in this process) for the end-to-end options, whose every step needs
fresh crops. Options:
- `e2e-<px>`: the whole MobileNetV2 trainable at <px> (its BatchNorm statistics frozen, as always);
- `stem<k>-<px>`: the first k blocks frozen and cached (their maps read from memory), the rest trainable.

    python experiments/train_budget.py --out runs/budget/budget.json [--loader data/render-v2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.aden import ADen  # noqa: E402
from model.config import get_preset  # noqa: E402
from model.criterion import ADenCriterion  # noqa: E402
from model.evaluation.sections import splice_section  # noqa: E402
from model.hardware import describe_hardware  # noqa: E402
from model.portable_paths import portable  # noqa: E402
from model.training.loop import TrainingStep  # noqa: E402

MODEL = {"feature_norm": True, "reference_concat": True, "num_hypotheses": 1, "pooling": "spatial"}
LOSS = {"objective": "regression", "include_reference_image": False, "smooth_below_deg": 5.0}
OPTIONS = ("e2e-112", "e2e-128", "e2e-160", "stem7-160", "stem11-160", "stem14-160", "stem14-128")


def parse(option: str) -> tuple[int, int]:
    """(frozen stem blocks, image side) of an option's name."""
    kind, size = option.split("-")
    return (0 if kind == "e2e" else int(kind.removeprefix("stem"))), int(size)


def synthetic_batch(model: ADen, stem_blocks: int, size: int, sets: int, views: int) -> dict:
    images = torch.randn(sets * views, 3, size, size)
    if stem_blocks:
        with torch.no_grad():
            images = model.backbone.stem(images, stem_blocks)
    rotations = torch.linalg.qr(torch.randn(sets, views, 3, 3)).Q
    rotations = rotations * torch.linalg.det(rotations)[..., None, None]
    return {
        "images": images.reshape(sets, views, *images.shape[1:]),
        "crop_params": torch.randn(sets, views, 3) * 0.1,
        "rotations": rotations,
        "translations": torch.randn(sets, views, 3),
        "mask": torch.ones(sets, views, dtype=torch.bool),
    }


def time_option(option: str, sets: int, views: int, steps: int) -> dict:
    stem_blocks, size = parse(option)
    preset = get_preset("cpu")
    model = ADen(preset.model.replace(image_size=size, **MODEL))
    for parameter in model.backbone.net.features[:stem_blocks].parameters():
        parameter.requires_grad_(False)
    step = TrainingStep(model, ADenCriterion(preset.loss.replace(**LOSS)))
    parameters = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(parameters, lr=1e-4, fused=True)
    batch = synthetic_batch(model, stem_blocks, size, sets, views)
    model.train()
    seconds = []
    for i in range(steps + 2):  # two warm-up steps
        started = time.perf_counter()
        losses = step(batch, stem_blocks)
        optimizer.zero_grad(set_to_none=True)
        losses["loss"].backward()
        optimizer.step()
        if i >= 2:
            seconds.append(time.perf_counter() - started)
    median = statistics.median(seconds)
    trainable = sum(p.numel() for p in parameters)
    stem_rate = stem_crops_per_second(model, stem_blocks, size, sets * views) if stem_blocks else None
    return {
        "option": option,
        "stem_blocks": stem_blocks,
        "image_size": size,
        "images_per_step": sets * views,
        "step_seconds_median": median,
        "images_per_second": sets * views / median,
        "trainable_parameters": trainable,
        "stem_map_shape": list(batch["images"].shape[2:]) if stem_blocks else None,
        "stem_crops_per_second": stem_rate,
    }


def stem_crops_per_second(model: ADen, stem_blocks: int, size: int, crops: int, repeats: int = 3) -> float:
    """Building the stem cache: the frozen blocks' inference on a batch of crops, channels-last as the cache does."""
    model.eval()
    model.backbone.to(memory_format=torch.channels_last)
    images = torch.randn(crops, 3, size, size).contiguous(memory_format=torch.channels_last)
    seconds = []
    with torch.inference_mode():
        for i in range(repeats + 1):
            started = time.perf_counter()
            model.backbone.stem(images, stem_blocks)
            if i:
                seconds.append(time.perf_counter() - started)
    return crops / statistics.median(seconds)


def markdown(record: dict, train_frames: int, variants: int, sets: int, views: int, hours: float) -> str:
    """The budget table: steps an hour (at `sets` sets of `views` images), epochs an hour over `train_frames`,
    the stem cache's building time (`variants` crops a frame, decoding not counted), images in `hours`."""
    seen_by: dict[str, float] = {}
    lines = [
        f"| option | trainable parameters | train images/s | steps/h ({sets} sets of {views}) | epochs/h | "
        f"cache build (min, {variants} crops a frame) | decode images/s | images in {hours:g} h (cache built first) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in record["rows"]:
        rate = row["images_per_second"]
        if row.get("loader_images_per_second"):  # end to end: each step decodes its crops too, on the same cores
            rate = 1 / (1 / rate + 1 / row["loader_images_per_second"])
        build_s = variants * train_frames / row["stem_crops_per_second"] if row["stem_crops_per_second"] else 0.0
        seen = max(0.0, hours * 3600 - build_s) * rate
        seen_by[row["option"]] = seen
        decode = row.get("loader_images_per_second")
        lines.append(
            f"| {row['option']} | {row['trainable_parameters'] / 1e6:.2f} M | {rate:.0f} | "
            f"{3600 * rate / (sets * views):.0f} | {3600 * rate / train_frames:.2f} | "
            f"{build_s / 60:.0f} | {f'{decode:.0f}' if decode else '-'} | {seen / 1e3:.0f} k |"
        )
    best = max(seen_by, key=seen_by.get)
    end_to_end = {k: v for k, v in seen_by.items() if k.startswith("e2e-")}
    if end_to_end:
        e2e_best = max(end_to_end, key=end_to_end.get)
        lines += [
            "",
            f"The most training images in {hours:g} h: **{best}**, {seen_by[best] / 1e3:.0f} k against "
            f"{seen_by[e2e_best] / 1e3:.0f} k for the best end-to-end option ({e2e_best}), "
            f"{seen_by[best] / max(seen_by[e2e_best], 1):.1f}x, with the cache built first.",
        ]
    return "\n".join(lines)


def loader_rate(data: Path, size: int, sets: int, views: int, batches: int) -> float:
    """Images a second that one process decodes and crops (with the training jitter) from `data`'s train split."""
    import numpy as np

    from model.data.co3d import CO3DDataset

    dataset = CO3DDataset(data, None, "train", size, (views, views), jitter=True)
    rng = np.random.default_rng(0)
    started = time.perf_counter()
    for _ in range(batches * sets):
        s = int(rng.integers(len(dataset.sequences)))
        frames = rng.choice(len(dataset.sequences[s].frames), size=views, replace=False).tolist()
        dataset.get_set(s, frames, rng=rng)
    return batches * sets * views / (time.perf_counter() - started)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--options", nargs="*", default=list(OPTIONS))
    parser.add_argument("--sets", type=int, default=16, help="sets a step")
    parser.add_argument("--views", type=int, default=5, help="images a set (the mean of N in 2..8)")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--loader", type=Path, default=None, help="a data-v2 root: also time its decoding")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--markdown", type=Path, default=None, help="a page to write the budget section into")
    parser.add_argument("--train-frames", type=int, default=172_872, help="frames of data v2's training split")
    args = parser.parse_args()
    torch.manual_seed(0)
    rows = []
    for option in args.options:
        row = time_option(option, args.sets, args.views, args.steps)
        if args.loader is not None and row["stem_blocks"] == 0:
            row["loader_images_per_second"] = loader_rate(args.loader, row["image_size"], args.sets, args.views, 3)
        print(json.dumps(row), flush=True)
        rows.append(row)
    record = {
        "hardware": describe_hardware(),
        "torch": torch.__version__,
        "command": portable(" ".join(sys.argv)),
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2))
    if args.markdown is not None:
        table = markdown(record, args.train_frames, 1, 64, args.views, 2.0)
        body = (
            "### The budget: training images a second of each way to train the backbone (issue 29)\n\n"
            "Forward + backward of the warm start's step (pose regression, M = 1, the fusion and the heads included; "
            f"synthetic inputs, {args.sets} sets of {args.views} images, median of {args.steps} steps) on "
            f"{record['hardware']}. `e2e-<px>`: the whole MobileNetV2 trainable at <px> (decoding data v2's frames "
            "counted in, in the same process); `stem<k>-<px>`: the first k blocks frozen and read from a stem cache "
            f"(the evaluation crop of each of the training split's {args.train_frames:,} frames, built once a machine: "
            "its minutes counted in the last column). Epochs over the training split.\n\n"
            f"{table}\n\nCommand: `{record['command']}`."
        )
        args.markdown.write_text(splice_section(args.markdown.read_text(), "budget", body))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Training the box finder on a render's masks: `aden box-finder train`.

The loss is per-pixel binary cross-entropy plus a soft Dice term (the object is a small share of most photos, and
Dice weighs it as a whole) on the stride-4 map against the mask averaged into its cells. The threshold that turns
the map into a box is chosen on the validation split, by the mean IoU of the found boxes with the mask boxes; the
weights file keeps it, the recipe and the validation figures in its metadata.
"""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from model.box_finder.augment import augment, plain
from model.box_finder.data import MaskedPhotos
from model.box_finder.locate import box_from_logits, box_iou
from model.box_finder.network import INPUT_SIZE, STRIDE, BoxFinderNet

log = logging.getLogger(__name__)
THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7)


def mask_loss(logits: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
    """BCE + soft Dice of (B, 1, h, w) logits against (B, 1, H, W) masks in [0, 1] (averaged into the cells)."""
    target = F.adaptive_avg_pool2d(masks, logits.shape[-2:])
    bce = F.binary_cross_entropy_with_logits(logits, target)
    prob = torch.sigmoid(logits)
    inter = (prob * target).sum(dim=(1, 2, 3))
    dice = 1 - (2 * inter + 1) / (prob.sum(dim=(1, 2, 3)) + target.sum(dim=(1, 2, 3)) + 1)
    return bce + dice.mean()


@torch.no_grad()
def validation_logits(net: BoxFinderNet, data: MaskedPhotos, batch_size: int = 256) -> np.ndarray:
    net.eval()
    out = [net(plain(data.photos[i : i + batch_size], INPUT_SIZE)) for i in range(0, len(data), batch_size)]
    return torch.cat(out)[:, 0].numpy()


def box_ious(logits: np.ndarray, data: MaskedPhotos, threshold: float) -> np.ndarray:
    """Per photo: IoU of the found box with the mask box (0 where nothing was found)."""
    ious = np.zeros(len(logits))
    for i, (cell_logits, box, (width, height)) in enumerate(zip(logits, data.boxes, data.sizes, strict=True)):
        found = box_from_logits(cell_logits, int(width), int(height), threshold)
        ious[i] = box_iou(found.box, tuple(box.tolist())) if found else 0.0
    return ious


def choose_threshold(logits: np.ndarray, data: MaskedPhotos) -> tuple[float, dict[str, float]]:
    means = {f"{t:.1f}": float(box_ious(logits, data, t).mean()) for t in THRESHOLDS}
    best = max(means, key=means.__getitem__)
    return float(best), means


def train(
    train_data: MaskedPhotos,
    val_data: MaskedPhotos,
    steps: int,
    batch_size: int,
    lr: float,
    seed: int,
    log_every: int = 100,
) -> tuple[BoxFinderNet, list[dict]]:
    """The trained network and its curve (step, loss, validation IoU at 0.5)."""
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    net = BoxFinderNet(pretrained=True)
    pretrained = list(net.late.parameters())
    fresh = [p for name, p in net.named_parameters() if p.requires_grad and not name.startswith("late.")]
    optimizer = torch.optim.AdamW(
        [{"params": pretrained, "lr": lr * 0.2}, {"params": fresh, "lr": lr}], weight_decay=1e-4
    )
    warmup = min(200, steps // 10)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: min(1.0, (s + 1) / warmup) * 0.5 * (1 + math.cos(math.pi * min(s, steps) / steps))
    )
    curve: list[dict] = []
    started, running = time.monotonic(), []
    for step in range(1, steps + 1):
        net.train()
        index = torch.randint(0, len(train_data), (batch_size,), generator=generator)
        photos, masks = augment(train_data.photos[index], train_data.masks[index], INPUT_SIZE, generator)
        loss = mask_loss(net(photos), masks)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        running.append(float(loss.detach()))
        if step % log_every == 0 or step == steps:
            iou = float(box_ious(validation_logits(net, val_data), val_data, 0.5).mean())
            point = {
                "step": step,
                "loss": float(np.mean(running)),
                "val_iou": iou,
                "seconds": time.monotonic() - started,
            }
            curve.append(point)
            log.info("step %d loss %.4f val IoU %.3f (%.0f s)", step, point["loss"], iou, point["seconds"])
            running = []
    return net, curve


def save(net: BoxFinderNet, path: Path, metadata: dict) -> None:
    from safetensors.torch import save_file

    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.contiguous() for k, v in net.state_dict().items()}
    save_file(state, str(path), metadata={k: v if isinstance(v, str) else json.dumps(v) for k, v in metadata.items()})


assert INPUT_SIZE % STRIDE == 0

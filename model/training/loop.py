"""The training loop: Adam, optional bf16 autocast, progress bar, TensorBoard, checkpoints, resume, DDP."""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import nn
from tqdm import tqdm

from model.aden import ADen
from model.checkpoint import save_checkpoint
from model.criterion import ADenCriterion
from model.geometry import geodesic_distance
from model.hardware import bf16_supported  # noqa: F401  (re-exported: training code imports it from here)

log = logging.getLogger("aden.train")


@dataclass
class TrainConfig:
    steps: int = 10_000
    lr: float = 1e-4  # the paper's Adam learning rate
    lr_schedule: str = "constant"  # or "cosine" (decay to 10% over `steps`, after `warmup_steps`)
    warmup_steps: int = 0
    grad_clip: float = 1.0  # max gradient norm; 0 turns clipping off
    bf16: bool = False  # autocast matmuls and convolutions to bfloat16 (fast on AMX / AVX512-BF16 CPUs)
    log_every: int = 25
    checkpoint_every: int = 500
    seed: int = 0
    # A wall-clock budget (0: none): the run stops after the step that crosses it and saves its checkpoint (a lent
    # GPU's minutes are counted; the schedule is by steps, so a run stopped early ends before its schedule does).
    max_seconds: float = 0.0


class TrainingStep(nn.Module):
    """Model + criterion as one module, so DistributedDataParallel sees the whole computation in forward."""

    def __init__(self, model: ADen, criterion: ADenCriterion) -> None:
        super().__init__()
        self.model, self.criterion = model, criterion

    def forward(self, batch: dict, start_block: int = 0) -> dict[str, torch.Tensor]:
        # ADen's own objective back-propagates through the few hypotheses it selects (ADenCriterion regenerates them).
        sparse = self.criterion.config.objective == "aden"
        outputs = self.model(
            batch["images"], batch["crop_params"], batch["mask"], start_block, not sparse, batch.get("matcher_maps")
        )
        losses = self.criterion(self.model, outputs, batch)
        losses["top1_acc15"] = top1_accuracy(outputs, batch, 15.0)
        return losses


@torch.no_grad()
def top1_accuracy(outputs: dict, batch: dict, degrees: float) -> torch.Tensor:
    """Share of non-reference images whose top-ranked rotation is within `degrees` of the truth."""
    best = outputs["pred_logits"].argmax(-1)  # (B, N)
    rotations = outputs["pred_rotations"]
    chosen = rotations.gather(2, best[..., None, None, None].expand(*best.shape, 1, 3, 3)).squeeze(2)
    errors = geodesic_distance(chosen.float(), batch["rotations"].float()).rad2deg()
    mask = batch["mask"].clone()
    mask[:, 0] = False
    return (errors[mask] < degrees).float().mean()


def learning_rate(config: TrainConfig, step: int) -> float:
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    if config.lr_schedule == "cosine":
        progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
        return config.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(1.0, progress))))
    return config.lr


def is_main_process() -> bool:
    return int(os.environ.get("RANK", "0")) == 0


def train(
    model: ADen,
    criterion: ADenCriterion,
    batches: Iterable[dict],
    config: TrainConfig,
    out_dir: str | Path,
    start_block: int = 0,
    resume: bool = False,
    metadata: dict[str, str] | None = None,
    device: str | torch.device = "cpu",
) -> dict[str, float]:
    """Runs `config.steps` optimiser steps; writes out_dir/checkpoint.safetensors (+ state.pt to resume)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    step_module: nn.Module = TrainingStep(model, criterion).to(device)
    distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
    if distributed:
        step_module = nn.parallel.DistributedDataParallel(step_module)
    parameters = [p for p in model.parameters() if p.requires_grad]
    # fused: one kernel over all parameters instead of one per tensor (0.017 -> 0.006 s a step, cpu preset).
    optimizer = torch.optim.Adam(parameters, lr=config.lr, fused=True)
    step = 0
    state_path = out_dir / "state.pt"
    if resume and state_path.is_file():
        state = torch.load(state_path, map_location="cpu", weights_only=False)
        model.load_state_dict(state["model"])
        # A state rebuilt from a committed checkpoint (scripts/learn_e2e.py on a fresh machine) has no optimizer
        # moments: Adam starts them afresh, its bias correction makes the first steps' size right again.
        if "optimizer" in state:
            optimizer.load_state_dict(state["optimizer"])
        step = state["step"]
        log.info("resumed from %s at step %d%s", state_path, step, "" if "optimizer" in state else " (fresh Adam)")
    writer = None
    if is_main_process():
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out_dir / "tensorboard"))
        (out_dir / "train_config.json").write_text(json.dumps(asdict(config), indent=2))
    model.train()
    running: dict[str, float] = {}
    progress = tqdm(total=config.steps, initial=step, desc="train", disable=not is_main_process(), dynamic_ncols=True)
    started = time.time()
    iterator = iter(batches)
    out_of_time = False
    while step < config.steps and not out_of_time:
        batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in next(iterator).items()}
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(config, step)
        with torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16, enabled=config.bf16):
            losses = step_module(batch, start_block)
        optimizer.zero_grad(set_to_none=True)
        losses["loss"].float().backward()
        if config.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(parameters, config.grad_clip)
        optimizer.step()
        step += 1
        scalars = {key: float(value.detach()) for key, value in losses.items()}
        for key, value in scalars.items():
            running[key] = 0.95 * running.get(key, value) + 0.05 * value
        progress.update(1)
        out_of_time = config.max_seconds > 0 and time.time() - started >= config.max_seconds
        if out_of_time:
            log.info("stopping at step %d: the %.0f s budget is spent", step, config.max_seconds)
        if step % config.log_every == 0 or step == config.steps or out_of_time:
            progress.set_postfix(loss=f"{running['loss']:.3f}", acc15=f"{running['top1_acc15']:.2f}")
            if writer:
                for key, value in scalars.items():
                    writer.add_scalar(f"train/{key}", value, step)
                writer.add_scalar("train/lr", optimizer.param_groups[0]["lr"], step)
                writer.add_scalar("train/seconds", time.time() - started, step)
        if is_main_process() and (step % config.checkpoint_every == 0 or step == config.steps or out_of_time):
            # Seconds of this process's training (a resumed run counts from its resume).
            meta = {"train_steps": str(step), "train_seconds": f"{time.time() - started:.0f}", **(metadata or {})}
            save_checkpoint(out_dir / "checkpoint.safetensors", model, meta)
            torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": step}, state_path)
    progress.close()
    if writer:
        writer.close()
    return dict(running)

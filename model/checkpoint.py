"""Checkpoints as safetensors: the weights plus the `ModelConfig` that built them, in the file's metadata."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from model.aden import ADen
from model.config import ModelConfig

FORMAT = "aden-checkpoint/1"


def save_checkpoint(path: str | Path, model: ADen, metadata: dict[str, str] | None = None) -> Path:
    """Writes weights (fp32, contiguous) and config; `metadata` adds free-form strings (e.g. the recipe)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().float().contiguous().cpu() for k, v in model.state_dict().items()}
    meta = {"format": FORMAT, "config": json.dumps(model.config.to_dict()), **(metadata or {})}
    save_file(tensors, str(path), metadata=meta)
    return path


def read_metadata(path: str | Path) -> dict[str, str]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} not found")
    try:
        with safe_open(str(path), framework="pt") as handle:
            meta = handle.metadata() or {}
    except Exception as error:  # safetensors raises its own error types for corrupt headers
        raise ValueError(f"checkpoint {path} is not a readable safetensors file: {error}") from error
    if meta.get("format") != FORMAT:
        raise ValueError(f"checkpoint {path} has format {meta.get('format')!r}, expected {FORMAT!r}")
    return meta


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> ADen:
    """Builds the model from the stored config and loads every weight strictly; returns it in eval mode."""
    meta = read_metadata(path)
    config = ModelConfig.from_dict(json.loads(meta["config"]))
    # The weights come from the checkpoint: do not read (or require) the ImageNet initialisation.
    model = ADen(config.replace(pretrained_backbone=False, backbone_weights=None))
    from safetensors.torch import load_file

    model.load_state_dict(load_file(str(path), device=str(device)), strict=True)
    return model.to(device).eval()


# Where the shipped model lives once trained (issue 4); the server and the demo load it by default.
SHIPPED_CHECKPOINT = Path(__file__).parent / "weights" / "aden_cpu.safetensors"

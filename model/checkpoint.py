"""Checkpoints as safetensors: the weights plus the `ModelConfig` that built them, in the file's metadata.

A calibrated checkpoint also carries `temperature` (the discriminator's softmax temperature, model/calibration.py)
and `calibration` (JSON: how it was fitted); without them the temperature is 1, the raw softmax. A checkpoint that
is served with another ranking carries `ranking` (JSON: which, and at how many of the discriminator's candidates);
without it the discriminator ranks, as in the paper. The temperature is the discriminator's either way.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from model.aden import ADen
from model.config import ModelConfig

FORMAT = "aden-checkpoint/1"
TEMPERATURE_KEY, CALIBRATION_KEY, RANKING_KEY = "temperature", "calibration", "ranking"
DENSITY_RANKINGS = ("kde", "mm")
# A checkpoint that leaves out its frozen backbone stem (the first k MobileNetV2 blocks, never trained) stores k here;
# those weights load from the ImageNet wheel they came from, so the file holds only what training changed.
FROZEN_STEM_KEY = "frozen_stem_blocks"


def save_checkpoint(path: str | Path, model: ADen, metadata: dict[str, str] | None = None) -> Path:
    """Writes weights (fp32, contiguous) and config; `metadata` adds free-form strings (e.g. the recipe)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().float().contiguous().cpu() for k, v in model.state_dict().items()}
    meta = {"format": FORMAT, "config": json.dumps(model.config.to_dict()), **(metadata or {})}
    save_file(tensors, str(path), metadata=meta)
    return path


def stem_keys(model: ADen, blocks: int) -> set[str]:
    """State-dict keys of what a trained checkpoint leaves to the wheels: the first `blocks` backbone blocks
    (MobileNetV2's `features[:blocks]`, from the ImageNet wheel) and the frozen matcher (`matcher_features`, from
    its own wheel), which no training changes."""
    keys = {f"backbone.net.features.{key}" for key in model.backbone.net.features[:blocks].state_dict()}
    matcher = getattr(model.backbone, "matcher", None)
    return keys | ({f"backbone.matcher.{key}" for key in matcher.state_dict()} if matcher is not None else set())


def save_trained_checkpoint(
    path: str | Path, model: ADen, frozen_stem_blocks: int, metadata: dict[str, str] | None = None
) -> Path:
    """A checkpoint without the frozen stem's tensors (they are ImageNet's, from the weights wheel), written
    atomically: the trained tensors of a run that trains all but the stem, small enough to commit."""
    if model.config.backbone != "mobilenet_v2":
        raise ValueError("only MobileNetV2 can leave its stem to the weights wheel")
    frozen = stem_keys(model, frozen_stem_blocks)
    state = model.state_dict()
    imagenet = ADen(model.config.replace(pretrained_backbone=True, backbone_weights=None)).state_dict()
    changed = [k for k in sorted(frozen) if not torch.equal(state[k].cpu(), imagenet[k])]
    if changed:  # leaving them out would silently replace trained weights by ImageNet's at load
        raise ValueError(
            f"the first {frozen_stem_blocks} blocks are not ImageNet's, or the matcher not its wheel's "
            f"(e.g. {changed[:3]})"
        )
    tensors = {k: v.detach().float().contiguous().cpu() for k, v in state.items() if k not in frozen}
    meta = {"format": FORMAT, "config": json.dumps(model.config.to_dict()), **(metadata or {})}
    return _write_atomically(path, tensors, {**meta, FROZEN_STEM_KEY: str(frozen_stem_blocks)})


def _write_atomically(path: str | Path, tensors: dict[str, torch.Tensor], meta: dict[str, str]) -> Path:
    """Writes beside `path`, then renames over it: a reader never sees half a checkpoint."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    save_file(tensors, str(partial), metadata=meta)
    partial.replace(path)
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
    tensors = load_file(str(path), device=str(device))
    if FROZEN_STEM_KEY not in meta:
        # The weights come from the checkpoint: do not read (or require) the ImageNet initialisation.
        model = ADen(config.replace(pretrained_backbone=False, backbone_weights=None))
        model.load_state_dict(tensors, strict=True)
        return model.to(device).eval()
    # The frozen stem comes from the ImageNet wheel; every other tensor must be in the file, and nothing else.
    model = ADen(config.replace(pretrained_backbone=True, backbone_weights=None))
    result = model.load_state_dict(tensors, strict=False)
    stem = stem_keys(model, int(meta[FROZEN_STEM_KEY]))
    missing = set(result.missing_keys) - stem
    if missing or result.unexpected_keys:
        raise ValueError(
            f"checkpoint {path} does not fit its model: {len(missing)} tensors missing (e.g. {sorted(missing)[:3]}), "
            f"{len(result.unexpected_keys)} unexpected (e.g. {result.unexpected_keys[:3]})"
        )
    return model.to(device).eval()


def temperature_of(meta: dict[str, str]) -> float:
    """The stored softmax temperature of a checkpoint's metadata (1.0 when it was never calibrated)."""
    text = meta.get(TEMPERATURE_KEY)
    if text is None:
        return 1.0
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"checkpoint metadata {TEMPERATURE_KEY}={text!r} is not a finite number > 0")
    return value


def read_temperature(path: str | Path) -> float:
    return temperature_of(read_metadata(path))


def write_calibrated(source: str | Path, out: str | Path, temperature: float, calibration: dict) -> Path:
    """A copy of `source` with `temperature` and its `calibration` record in the metadata; the weights unchanged.

    `out` may be `source` itself: the new file is written beside it and then renamed over it."""
    if not (math.isfinite(temperature) and temperature > 0):
        raise ValueError(f"temperature must be a finite number > 0, got {temperature}")
    meta = read_metadata(source)
    tensors = load_file(str(source))
    meta.update({TEMPERATURE_KEY: repr(float(temperature)), CALIBRATION_KEY: json.dumps(calibration, sort_keys=True)})
    return _write_atomically(out, tensors, meta)


@dataclass(frozen=True)
class RankingChoice:
    """How a checkpoint's hypotheses are ranked when served (model/postprocess.py): a density ranking and the number
    of the discriminator's candidates it scores (None: all M)."""

    ranking: str
    candidates: int | None


def ranking_of(meta: dict[str, str]) -> RankingChoice | None:
    """The stored ranking of a checkpoint's metadata; None when the discriminator ranks (no record)."""
    text = meta.get(RANKING_KEY)
    if text is None:
        return None
    try:
        record = json.loads(text)
        choice = RankingChoice(record["ranking"], record.get("candidates"))
    except (ValueError, KeyError, TypeError) as error:
        raise ValueError(f"checkpoint metadata {RANKING_KEY}={text!r} is not a ranking record: {error}") from error
    _check_ranking(choice)
    return choice


def read_ranking(path: str | Path) -> RankingChoice | None:
    return ranking_of(read_metadata(path))


def _check_ranking(choice: RankingChoice) -> None:
    if choice.ranking not in DENSITY_RANKINGS:
        raise ValueError(f"a stored ranking must be one of {DENSITY_RANKINGS}, got {choice.ranking!r}")
    if choice.candidates is not None and not (isinstance(choice.candidates, int) and choice.candidates >= 1):
        raise ValueError(f"a stored ranking's candidates must be an integer >= 1, got {choice.candidates!r}")


def write_ranking(source: str | Path, out: str | Path, choice: RankingChoice) -> Path:
    """A copy of `source` served with `choice`; the weights and the temperature unchanged. `out` may be `source`."""
    _check_ranking(choice)
    meta = read_metadata(source)
    tensors = load_file(str(source))
    meta[RANKING_KEY] = json.dumps(asdict(choice), sort_keys=True)
    return _write_atomically(out, tensors, meta)


# Where the shipped model lives once trained (issue 4); the server and the demo load it by default.
SHIPPED_CHECKPOINT = Path(__file__).parent / "weights" / "aden_cpu.safetensors"
# The box finder served beside it (model/box_finder): where the object is in a photo sent without a box.
SHIPPED_FINDER = Path(__file__).parent / "weights" / "box_finder.safetensors"

"""Starting a model with a matcher's map (`ModelConfig.matcher_features`) from a checkpoint without one.

The matcher's part of each image's vector is appended after the backbone's, so the fusion's input projection gains
columns for it (twice with `reference_concat`: the image's token and image 1's). Those columns start at zero and
everything else is the checkpoint's, so the grown model computes exactly what the checkpoint did until training
moves the new columns: the change of inputs can be judged against the same continuation without it.
"""

from __future__ import annotations

import torch

from model.aden import ADen
from model.config import ModelConfig

INPUT_PROJECTION = "fusion.input_proj.weight"


def token_columns(config: ModelConfig) -> list[tuple[str, int]]:
    """The fusion's input columns in order, as (part, width): backbone, matcher, crop, and again for image 1."""
    one = [("backbone", config.backbone_dim), ("matcher", config.matcher_dim), ("crop", config.crop_encoding_dim)]
    return one * 2 if config.reference_concat else one


def grown_state(initial: ADen, model: ADen) -> dict[str, torch.Tensor]:
    """`model`'s state dict holding `initial`'s weights, `model` being `initial` with a matcher's map added."""
    old, new = initial.config, model.config
    if old.matcher_features or not new.matcher_features:
        raise ValueError("growing adds a matcher to a checkpoint without one")
    same = {"matcher_features": new.matcher_features, "matcher_grid": new.matcher_grid, "backbone_weights": None}
    if old.replace(**same, pretrained_backbone=new.pretrained_backbone) != new.replace(backbone_weights=None):
        raise ValueError("the checkpoint differs from the model by more than the matcher's map")
    state = model.state_dict()
    for key, value in initial.state_dict().items():
        if key == INPUT_PROJECTION:
            continue
        if key in ("feature_mean", "feature_std"):  # the matcher's part is fitted apart (fit_matcher_norm)
            state[key][: old.backbone_dim] = value
            continue
        state[key] = value
    weight = torch.zeros_like(state[INPUT_PROJECTION])
    source, start_old, start_new = initial.state_dict()[INPUT_PROJECTION], 0, 0
    for (part, width), (_, old_width) in zip(token_columns(new), token_columns(old), strict=True):
        if part != "matcher":
            weight[:, start_new : start_new + width] = source[:, start_old : start_old + old_width]
        start_new, start_old = start_new + width, start_old + old_width
    state[INPUT_PROJECTION] = weight
    return state


@torch.no_grad()
def fit_matcher_norm(model: ADen, matcher_maps: torch.Tensor) -> None:
    """Sets `feature_norm`'s statistics of the matcher's part from cached matcher maps (V, C, g, g)."""
    flat = matcher_maps.flatten(1).float()
    part = slice(model.config.backbone_dim, model.config.feature_dim)
    model.feature_mean[part] = flat.mean(0)
    model.feature_std[part] = flat.std(0) + 1e-3  # the floor of fit_feature_norm

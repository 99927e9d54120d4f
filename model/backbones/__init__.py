"""Image backbones: (B, 3, H, W) -> (B, feature_dim), built from a `ModelConfig`."""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import nn

from model.backbones.mobilenet_v2 import MobileNetV2, shipped_weights_path
from model.backbones.resnet_aa import AntiAliasedResNet50
from model.backbones.tiny_cnn import TinyCNN
from model.config import MOBILENET_TRUNK_CHANNELS, ModelConfig

log = logging.getLogger(__name__)

# Keys of an ImageNet classifier checkpoint that a pooled-feature backbone has no place for.
_CLASSIFIER_PREFIXES = ("fc.", "classifier.")
_NORM_STATISTICS = ("running_mean", "running_var", "num_batches_tracked")


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """Loads a state dict from .safetensors or a torch .pth/.pt file (tensors only, no pickled code)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"backbone weights {path} not found")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    return {k.removeprefix("module."): v for k, v in state.items()}


def spatial_pool(config: ModelConfig) -> nn.Module:
    """ModelConfig.pooling = "spatial": a trainable 1x1 conv on MobileNetV2's stride-32 trunk map (then flattened)."""
    return nn.Sequential(nn.Conv2d(MOBILENET_TRUNK_CHANNELS, config.spatial_channels, 1), nn.ReLU(inplace=True))


class MobileNetV2Backbone(nn.Module):
    """ImageNet MobileNetV2 features with its BatchNorm frozen.

    Sets of 2-10 images make tiny, correlated batches: batch statistics would be noisy and would let
    one image's features depend on the others of its batch (and on padding). So the norms keep their
    ImageNet statistics (eval mode) while their affine parameters still train, as DETR does.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.net = MobileNetV2()
        weights = config.backbone_weights or (shipped_weights_path() if config.pretrained_backbone else None)
        if weights is not None:
            self.net.load_state_dict(read_state_dict(weights), strict=True)
        self.net.classifier = nn.Identity()
        self.pool: nn.Module | None = None
        self.keep_patches = config.pooling == "patches"
        if config.pca_channels:
            # Block 19: the PCA projection (identity-free until fit_pca_projection sets it).
            self.net.features.append(nn.Conv2d(self.net.features[-1][0].out_channels, config.pca_channels, 1))
        self.flatten = config.pooling == "flatten"
        if config.pooling == "spatial":
            # The 1x1 conv to 1280 channels is replaced by a narrower trainable one whose map is kept whole.
            self.net.features[-1] = nn.Identity()
            self.pool = spatial_pool(config)
        self.matcher: nn.Module | None = None
        if config.matcher_features:
            from model.backbones.matcher_maps import DenseDescriptors

            self.matcher = DenseDescriptors(
                config.matcher_features, config.matcher_grid, config.pretrained_backbone, config.image_size
            )

    def train(self, mode: bool = True) -> MobileNetV2Backbone:
        super().train(mode)
        for module in self.modules():
            if isinstance(module, nn.BatchNorm2d):
                module.eval()
        return self

    def forward(
        self, images: torch.Tensor, start_block: int = 0, matcher_maps: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(B, 3, H, W) -> (B, feature_dim), or (B, h * w, feature_dim) patches with pooling "patches";
        with start_block = k, the input is instead the output of `stem(x, k)`, and a model with a matcher takes
        the crops' cached matcher maps (B, C, g, g) beside it (model/training/sources.py)."""
        features = self._backbone_features(self.net.features[start_block:](images))
        if self.matcher is None:
            return features
        if matcher_maps is None:
            if start_block:
                raise ValueError("a stem map cannot give the matcher's map: pass the cached matcher_maps")
            matcher_maps = self.matcher(images)
        return torch.cat([features, matcher_maps.flatten(1).to(features.dtype)], dim=1)

    def _backbone_features(self, x: torch.Tensor) -> torch.Tensor:
        if self.pool is not None:
            return self.pool(x).flatten(1)
        if self.flatten:
            return x.flatten(1)
        if self.keep_patches:
            return x.flatten(2).transpose(1, 2)
        return x.mean(dim=(2, 3))

    def stem(self, images: torch.Tensor, blocks: int) -> torch.Tensor:
        """The feature map after the first `blocks` blocks. With those blocks frozen it can be computed once
        and cached, and training runs only the rest (the CPU training recipe, model/training/)."""
        return self.net.features[:blocks](images)


@torch.no_grad()
def fit_pca_projection(backbone: MobileNetV2Backbone, mean: torch.Tensor, basis: torch.Tensor) -> None:
    """Sets block 19 (ModelConfig.pca_channels) to x -> (x - mean) @ basis per position: mean (C,), basis (C, k)."""
    conv = backbone.net.features[-1]
    conv.weight.copy_(basis.T[:, :, None, None])
    conv.bias.copy_(-(mean @ basis))


def pca_basis(patches: torch.Tensor, channels: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean (C,), basis (C, channels)) of patches (P, C): their principal directions, largest first."""
    mean = patches.mean(0)
    _, _, v = torch.linalg.svd(patches - mean, full_matrices=False)
    return mean, v[:channels].T


def load_matching_weights(module: nn.Module, state: dict[str, torch.Tensor]) -> tuple[list[str], list[str]]:
    """Loads an ImageNet checkpoint into a GroupNorm network by name; returns (missing, unexpected) keys.

    BatchNorm statistics and the classifier have no counterpart and are dropped; everything else must
    match, so a checkpoint of the wrong architecture fails loudly instead of half-loading.
    """
    state = {
        k: v for k, v in state.items() if not k.startswith(_CLASSIFIER_PREFIXES) and not k.endswith(_NORM_STATISTICS)
    }
    result = module.load_state_dict(state, strict=False)
    missing = [k for k in result.missing_keys if not k.endswith("filt")]
    if missing or result.unexpected_keys:
        raise ValueError(
            f"backbone weights do not fit: {len(missing)} missing (e.g. {missing[:3]}), "
            f"{len(result.unexpected_keys)} unexpected (e.g. {result.unexpected_keys[:3]})"
        )
    return missing, list(result.unexpected_keys)


def build_backbone(config: ModelConfig) -> nn.Module:
    if config.backbone == "mobilenet_v2":
        return MobileNetV2Backbone(config)
    if config.backbone == "resnet50_aa":
        net = AntiAliasedResNet50()
        if config.backbone_weights:
            load_matching_weights(net, read_state_dict(config.backbone_weights))
            log.info("loaded ResNet-50 weights from %s", config.backbone_weights)
        return net
    if config.backbone == "tiny_cnn":
        return TinyCNN()
    raise ValueError(f"unknown backbone {config.backbone!r}")

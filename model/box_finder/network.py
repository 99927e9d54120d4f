"""The box finder's network: where the object is in a whole photo, as a foreground probability map.

A user sends photos, not boxes; the pose model was trained on crops around the object's box. This network runs
before the crop, on the whole upright photo squashed to INPUT_SIZE x INPUT_SIZE, and predicts the object's mask at
stride 4 (model/box_finder/locate.py turns it into a box). It has to cost a few percent of the pose model's forward,
so it is MobileNetV2's first seven blocks (ImageNet, the same weights the pose backbone starts from) and a small
decoder: blocks 0-3 stay frozen (pretrained early layers transfer better off the renders it is trained on;
Hinterstoisser et al. 2018), blocks 4-6 and the decoder are trained on the renders' masks
(model/box_finder/training.py). A global context vector (the map's mean, as squeeze-and-excitation does) tells the
decoder which of several things in the photo is the one in the middle of the capture.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from model.backbones import read_state_dict
from model.backbones.mobilenet_v2 import MobileNetV2, shipped_weights_path

INPUT_SIZE = 96  # the squashed photo's side: 1.6 ms for 9 photos in ONNX Runtime on one core (docs/boxes.md)
STRIDE = 4  # the probability map is INPUT_SIZE / 4 cells across
FROZEN_BLOCKS = 4  # MobileNetV2 blocks 0-3 (stride 4, 24 channels) keep their ImageNet weights
TRAINED_BLOCKS = 7  # blocks 4-6 (stride 8, 32 channels) train
EARLY_CHANNELS, LATE_CHANNELS, DECODER_CHANNELS = 24, 32, 32


class BoxFinderNet(nn.Module):
    """(B, 3, INPUT_SIZE, INPUT_SIZE) ImageNet-normalised photos -> (B, 1, INPUT_SIZE/4, INPUT_SIZE/4) mask logits."""

    def __init__(self, pretrained: bool = True) -> None:
        super().__init__()
        mobilenet = MobileNetV2()
        if pretrained:
            mobilenet.load_state_dict(read_state_dict(shipped_weights_path()), strict=True)
        self.early = mobilenet.features[:FROZEN_BLOCKS]
        self.late = mobilenet.features[FROZEN_BLOCKS:TRAINED_BLOCKS]
        for parameter in self.early.parameters():
            parameter.requires_grad_(False)
        self.context = nn.Sequential(
            nn.Conv2d(LATE_CHANNELS, DECODER_CHANNELS, 3, padding=2, dilation=2), nn.ReLU(inplace=True)
        )
        self.global_gate = nn.Linear(DECODER_CHANNELS, DECODER_CHANNELS)
        self.lateral = nn.Conv2d(EARLY_CHANNELS, DECODER_CHANNELS, 1)
        self.head = nn.Sequential(
            nn.Conv2d(DECODER_CHANNELS, 16, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(16, 1, 1)
        )

    def train(self, mode: bool = True) -> BoxFinderNet:
        # Photos of one batch are unrelated, but the served batch is one photo: the norms keep ImageNet's statistics.
        super().train(mode)
        for module in self.modules():
            if isinstance(module, nn.BatchNorm2d):
                module.eval()
        return self

    def forward(self, photos: torch.Tensor) -> torch.Tensor:
        early = self.early(photos)  # (B, 24, S/4, S/4)
        context = self.context(self.late(early))  # (B, 32, S/8, S/8)
        gate = torch.sigmoid(self.global_gate(context.mean(dim=(2, 3))))[:, :, None, None]  # (B, 32, 1, 1)
        up = F.interpolate(context * gate, size=early.shape[-2:], mode="bilinear", align_corners=False)
        return self.head(F.relu(up + self.lateral(early)))  # (B, 1, S/4, S/4)

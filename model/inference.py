"""Inference without training code: photos (and optional boxes) in, ranked poses per photo out.

The one predictor behind the demo, the evaluation and the service: it owns the model, the
preprocessing and the ranking, and batches any number of sets of 2-10 photos into one forward pass.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from PIL import Image

from model.aden import ADen
from model.checkpoint import load_checkpoint
from model.config import get_preset
from model.postprocess import ImagePoses, Ranking, rank_hypotheses
from model.preprocess import BoxXYXY, centre_square_box, crop_and_resize, crop_parameters, square_box

MIN_IMAGES, MAX_IMAGES = 2, 10


class PosePredictor:
    def __init__(self, model: ADen, device: str | torch.device = "cpu", ranking: Ranking = "discriminator") -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.config = model.config
        self.ranking = ranking

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu") -> PosePredictor:
        return cls(load_checkpoint(path, device), device)

    @classmethod
    def from_preset(cls, name: str, device: str | torch.device = "cpu") -> PosePredictor:
        """An untrained network of a preset (ImageNet backbone where it has one): for tests and demos."""
        return cls(ADen(get_preset(name).model), device)

    def prepare(self, image: Image.Image, box: BoxXYXY | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One photo -> (crop (3, S, S), crop parameters (3,)). No box: the largest centred square."""
        width, height = image.size
        square = centre_square_box(width, height) if box is None else square_box(box)
        return crop_and_resize(image, square, self.config.image_size), crop_parameters(square, width, height)

    @torch.inference_mode()
    def predict_prepared(
        self, sets: Sequence[tuple[torch.Tensor, torch.Tensor]], top_k: int = 5
    ) -> list[list[ImagePoses]]:
        """Sets of prepared crops (N_b, 3, S, S) and crop parameters (N_b, 3) -> per set, per image poses."""
        for crops, _ in sets:
            if not MIN_IMAGES <= len(crops) <= MAX_IMAGES:
                raise ValueError(f"a set needs {MIN_IMAGES}-{MAX_IMAGES} images, got {len(crops)}")
        n_max = max(len(crops) for crops, _ in sets)
        size = self.config.image_size
        images = torch.zeros(len(sets), n_max, 3, size, size)
        crop_params = torch.zeros(len(sets), n_max, 3)
        mask = torch.zeros(len(sets), n_max, dtype=torch.bool)
        for b, (crops, params) in enumerate(sets):
            images[b, : len(crops)], crop_params[b, : len(crops)], mask[b, : len(crops)] = crops, params, True
        outputs = self.model(images.to(self.device), crop_params.to(self.device), mask.to(self.device))
        outputs = {k: v.cpu() if torch.is_tensor(v) else v for k, v in outputs.items()}
        return rank_hypotheses(outputs, mask, top_k, self.ranking)

    def predict(
        self, images: Sequence[Image.Image], boxes: Sequence[BoxXYXY | None] | None = None, top_k: int = 5
    ) -> list[ImagePoses]:
        """2-10 photos of one object, the first being the reference -> ranked poses per photo."""
        boxes = [None] * len(images) if boxes is None else list(boxes)
        if len(boxes) != len(images):
            raise ValueError(f"got {len(boxes)} boxes for {len(images)} images: give one box (or None) per image")
        prepared = [self.prepare(image, box) for image, box in zip(images, boxes, strict=True)]
        crops = torch.stack([c for c, _ in prepared])
        params = torch.stack([p for _, p in prepared])
        return self.predict_prepared([(crops, params)], top_k)[0]

"""Inference without training code: photos (and optional boxes) in, ranked poses per photo out.

The one predictor behind the demo, the evaluation and the service: it owns the model, the
preprocessing and the ranking, and batches any number of sets of 2-10 photos into one forward pass.
It also owns the fast path (model/fast_path.py): precision (fp32, or bf16 autocast where the hardware
has it) and the backbone's memory layout.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import torch
from PIL import Image

from model.aden import ADen
from model.checkpoint import load_checkpoint
from model.config import get_preset
from model.fast_path import (
    Precision,
    compile_model,
    compute_context,
    fold_batchnorm,
    resolve_precision,
    store_bf16,
    use_channels_last,
)
from model.onnx_runtime import OnnxRuntimeForward
from model.postprocess import ImagePoses, Ranking, rank_hypotheses
from model.preprocess import (
    BoxXYXY,
    centre_square_box,
    crop_and_resize,
    crop_parameters,
    normalize_pixels,
    square_box,
)

MIN_IMAGES, MAX_IMAGES = 2, 10
Runtime = Literal["torch", "onnxruntime"]
RUNTIMES: tuple[str, ...] = ("torch", "onnxruntime")


class PosePredictor:
    """precision: "fp32", "bf16" (autocast of the backbone and fusion; heads in fp32), "bf16-all" (heads too, for
    measurements) or "auto" (bf16 where native: AMX / AVX512-BF16, a bf16 GPU; else fp32).
    channels_last: the backbone's weights and inputs in channels-last layout (faster with oneDNN).
    fold_norms: the backbone's frozen BatchNorms folded into its convolutions (and, under bf16, its convolution
    weights stored in bf16): the same function, fewer passes over memory; the model is then inference-only.
    compile: torch.compile each part with dynamic shapes (model/fast_path.py: compile_model); the first forward
    of each new kind of shape compiles (about a minute on 2 cores), later ones are faster.
    runtime: "torch", or "onnxruntime": the fp32 forward exported at construction and run by ONNX Runtime on
    the CPU (model/onnx_runtime.py); precision then resolves to fp32 and the norms are folded.
    """

    def __init__(
        self,
        model: ADen,
        device: str | torch.device = "cpu",
        ranking: Ranking = "discriminator",
        precision: str = "fp32",
        channels_last: bool = False,
        fold_norms: bool = False,
        compile: bool = False,
        runtime: Runtime = "torch",
    ) -> None:
        self.device = torch.device(device)
        if runtime not in RUNTIMES:
            raise ValueError(f"unknown runtime {runtime!r}; choose one of {RUNTIMES}")
        if runtime == "onnxruntime":
            if self.device.type != "cpu" or compile or precision not in ("auto", "fp32"):
                raise ValueError(
                    "the onnxruntime runtime runs the fp32 forward on the CPU: use device cpu, precision auto or "
                    "fp32, and no compile"
                )
            precision, fold_norms = "fp32", True
        self.model = model.to(self.device).eval()
        self.config = model.config
        self.ranking = ranking
        self.precision: Precision = resolve_precision(precision, self.device)
        self.channels_last = channels_last
        self.fold_norms = fold_norms
        if fold_norms:  # inference only: the model is the predictor's from here on
            fold_batchnorm(self.model.backbone)
            if self.precision != "fp32":
                store_bf16(self.model.backbone)
        if channels_last:
            use_channels_last(self.model)
        if compile:
            compile_model(self.model)
        self.runtime: Runtime = runtime
        self._onnx = None
        if runtime == "onnxruntime":
            sizes = range(MIN_IMAGES, MAX_IMAGES + 1)
            self._onnx = OnnxRuntimeForward(self.model, torch.get_num_threads(), sizes)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        device: str | torch.device = "cpu",
        precision: str = "fp32",
        channels_last: bool = False,
        fold_norms: bool = True,
        compile: bool = False,
        runtime: Runtime = "torch",
    ) -> PosePredictor:
        """The checkpoint's model, owned by the predictor: its frozen BatchNorms are folded into the convs."""
        model = load_checkpoint(path, device)
        return cls(
            model,
            device,
            precision=precision,
            channels_last=channels_last,
            fold_norms=fold_norms,
            compile=compile,
            runtime=runtime,
        )

    @classmethod
    def from_preset(cls, name: str, device: str | torch.device = "cpu") -> PosePredictor:
        """An untrained network of a preset (ImageNet backbone where it has one): for tests and demos."""
        return cls(ADen(get_preset(name).model), device)

    def compute(self):
        """The context of the backbone and fusion: bf16 autocast (bf16, bf16-all), or nothing for fp32."""
        return compute_context(self.precision, self.device)

    def heads_compute(self):
        """The context of the generator and discriminator: fp32, except with "bf16-all" (measured: bf16 heads
        flip the discriminator's top-1 choice on about 1 image in 5, model/fast_path.py)."""
        return compute_context(self.precision if self.precision == "bf16-all" else "fp32", self.device)

    def forward(
        self, images: torch.Tensor, crop_params: torch.Tensor, mask: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor | None]:
        """The model's forward on (B, N, 3, S, S) crops, in this predictor's precision and layout (no ranking)."""
        if mask is None:
            mask = torch.ones(images.shape[:2], dtype=torch.bool)
        if self._onnx is not None:
            return self._onnx(images, crop_params, mask)
        images = images.to(self.device)
        if self.channels_last:
            # (B, N, 3, S, S) has no channels-last format of its own: lay each (3, S, S) crop out as NHWC.
            flat = images.flatten(0, 1).contiguous(memory_format=torch.channels_last)
            images = flat.view(images.shape)  # views keep the NHWC strides per crop
        with self.compute():
            features = self.model.encode(images, crop_params.to(self.device), mask.to(self.device))
        with self.heads_compute():
            return self.model.heads(features.float())

    def prepare(self, image: Image.Image, box: BoxXYXY | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One photo -> (crop (3, S, S), crop parameters (3,)). No box: the largest centred square."""
        width, height = image.size
        square = centre_square_box(width, height) if box is None else square_box(box)
        return crop_and_resize(image, square, self.config.image_size), crop_parameters(square, width, height)

    @torch.inference_mode()
    def predict_prepared(
        self, sets: Sequence[tuple[torch.Tensor, torch.Tensor]], top_k: int = 5
    ) -> list[list[ImagePoses]]:
        """Sets of prepared crops (N_b, 3, S, S) and crop parameters (N_b, 3) -> per set, per image poses.

        Crops are normalised floats, or uint8 pixels (the service's), normalised here."""
        for crops, _ in sets:
            if not MIN_IMAGES <= len(crops) <= MAX_IMAGES:
                raise ValueError(f"a set needs {MIN_IMAGES}-{MAX_IMAGES} images, got {len(crops)}")
        n_max = max(len(crops) for crops, _ in sets)
        size = self.config.image_size
        images = torch.zeros(len(sets), n_max, 3, size, size)
        crop_params = torch.zeros(len(sets), n_max, 3)
        mask = torch.zeros(len(sets), n_max, dtype=torch.bool)
        for b, (crops, params) in enumerate(sets):
            if crops.dtype == torch.uint8:
                crops = normalize_pixels(crops)
            images[b, : len(crops)], crop_params[b, : len(crops)], mask[b, : len(crops)] = crops, params, True
        outputs = self.forward(images, crop_params, mask)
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

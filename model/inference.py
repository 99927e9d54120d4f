"""Inference without training code: photos (and optional boxes) in, ranked poses per photo out.

The one predictor behind the demo, the evaluation and the service: it owns the model, the
preprocessing and the ranking, and batches any number of sets of 2-10 photos into one forward pass.
It also owns the fast path (model/fast_path.py): precision (fp32, or bf16 autocast where the hardware
has it) and the backbone's memory layout.
"""

from __future__ import annotations

import importlib.util
import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import torch
from PIL import Image

from model.aden import ADen
from model.checkpoint import load_checkpoint, read_ranking, read_temperature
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
from model.file_digest import file_sha256
from model.hardware import bf16_supported
from model.onnx_runtime import OnnxRuntimeForward, OnnxSpin
from model.photos_temperature import read_photos_temperature
from model.postprocess import ImagePoses, Ranking, rank_hypotheses
from model.preprocess import (
    BoxXYXY,
    centre_square_box,
    crop_and_resize,
    crop_parameters,
    normalize_pixels_into,
    square_box,
)
from model.runtime_choice import faster_runtime
from model.two_view.settings import GeometrySettings

if TYPE_CHECKING:  # OpenCV is imported only when a request asks for geometry
    from model.multiview.evidence import FrameEvidence
    from model.two_view.epipolar import PairGeometry

# Per set, each image's evidence from the matches (index 0, image 1 itself, None): its FrameEvidence over every
# pair, or the pair (image 1, image i); None for a set without geometry.
SetPairs = Sequence["FrameEvidence | PairGeometry | None"] | None

log = logging.getLogger(__name__)
MIN_IMAGES, MAX_IMAGES = 2, 10
Runtime = Literal["auto", "torch", "onnxruntime"]
RUNTIMES: tuple[str, ...] = ("auto", "torch", "onnxruntime")


def resolve_runtime(runtime: str, device: torch.device, precision: str, compile: bool, backbone: str) -> str:
    """What the CPU's flags allow: "auto" -> ONNX Runtime for the fp32 CPU forward of a MobileNetV2 model (the one
    exported and tested) where the CPU has no native bf16 (the shipped model's 9-image call, alternated with
    torch's on the AVX2-only AMD EPYC: 61.6 against 68.0 ms idle, 0.39x torch's time with the machine loaded);
    torch elsewhere (bf16 autocast where native, a GPU, torch.compile, another backbone, or onnxruntime not
    installed). The predictor then keeps ONNX Runtime only if it is measured faster (model/runtime_choice.py).
    The service with runtime and precision both auto chooses among every candidate by measurement instead
    (model/measured_choice.py) and builds the predictor with the one chosen."""
    if runtime != "auto":
        return runtime
    fp32_cpu = device.type == "cpu" and not compile and precision in ("auto", "fp32")
    return "onnxruntime" if fp32_cpu and onnx_exportable(backbone) and not bf16_supported() else "torch"


def onnx_exportable(backbone: str) -> bool:
    """Whether ONNX Runtime can run this backbone's model here: onnxruntime installed, and MobileNetV2 (the one
    exported and tested; the tiny CNN's adaptive pooling does not export)."""
    return backbone == "mobilenet_v2" and importlib.util.find_spec("onnxruntime") is not None


class PosePredictor:
    """precision: "fp32", "bf16" (autocast of the backbone and fusion; heads in fp32), "bf16-all" (heads too, for
    measurements) or "auto" (bf16 where native: AMX / AVX512-BF16, a bf16 GPU; else fp32).
    channels_last: the backbone's weights and inputs in channels-last layout (faster with oneDNN).
    fold_norms: the backbone's frozen BatchNorms folded into its convolutions (and, under bf16, its convolution
    weights stored in bf16): the same function, fewer passes over memory; the model is then inference-only.
    compile: torch.compile each part with dynamic shapes (model/fast_path.py: compile_model); the first forward
    of each new kind of shape compiles (about a minute on 2 cores), later ones are faster.
    runtime: "torch", or "onnxruntime": the fp32 forward exported at construction (or read from `onnx_cache`)
    and run by ONNX Runtime on the CPU (model/onnx_runtime.py); precision then resolves to fp32 and the norms are
    folded; precision "int8" (onnxruntime only): the int8 backbone `aden quantize` wrote into `onnx_cache`, made
    from the checkpoint of `checkpoint_sha256` (from_checkpoint computes it), with fp32 fusion and heads
    (model/onnx_int8.py); "auto": resolve_runtime, then the faster of the two where it chose ONNX Runtime
    (measured here).
    geometry_settings: how strongly the photos' matches guide the ranking when a set comes with its pairs
    (predict_prepared's `geometry`; model/two_view/guidance.py).
    temperature: the discriminator's softmax temperature (model/calibration.py): probabilities and modes come from
    logits / temperature; from_checkpoint takes the checkpoint's (1, the raw softmax, when it has none).
    photos_temperature: the one for sets whose boxes the client did not send all of (predict_prepared's
    `photos_only`), fitted on the box finder's crops (model/photos_temperature.py); None: `temperature` for all.
    ranking, candidates: a density ranking ("kde", "mm") orders the hypotheses by the generated set's density (at
    the discriminator's top `candidates`, or all M), each carrying its share of it (model/postprocess.py) beside the
    discriminator's probability. from_checkpoint
    takes the checkpoint's stored ranking (model/checkpoint.py RankingChoice), the discriminator's when it has none.
    Photos guided by their matches are ranked as geometry_settings.ranking says: by the discriminator's guided
    logits, or by this predictor's own ranking with the guided logits as its weights.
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
        geometry_settings: GeometrySettings | None = None,
        temperature: float = 1.0,
        onnx_cache: Path | None = None,
        onnx_spin: OnnxSpin = "off",
        candidates: int | None = None,
        photos_temperature: float | None = None,
        checkpoint_sha256: str | None = None,
    ) -> None:
        for value in (temperature, temperature if photos_temperature is None else photos_temperature):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"temperature must be a finite number > 0, got {value}")
        if candidates is not None and candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        self.temperature = float(temperature)
        self.photos_temperature = None if photos_temperature is None else float(photos_temperature)
        self.candidates = candidates
        self.device = torch.device(device)
        self.geometry_settings = geometry_settings or GeometrySettings()
        if runtime not in RUNTIMES:
            raise ValueError(f"unknown runtime {runtime!r}; choose one of {RUNTIMES}")
        requested = runtime
        int8 = precision == "int8"  # the int8 backbone of `aden quantize` (model/onnx_int8.py): ONNX Runtime only
        if int8 and runtime != "onnxruntime":
            raise ValueError("precision int8 runs on ONNX Runtime: use runtime onnxruntime")
        runtime = resolve_runtime(runtime, self.device, precision, compile, model.config.backbone)
        if runtime == "onnxruntime":
            if self.device.type != "cpu" or compile or precision not in ("auto", "fp32", "int8"):
                raise ValueError(
                    "the onnxruntime runtime runs the fp32 forward on the CPU (or its int8 backbone): use device "
                    "cpu, precision auto, fp32 or int8, and no compile"
                )
            precision, fold_norms = ("int8" if int8 else "fp32"), True
        self.model = model.to(self.device).eval()
        self.config = model.config
        self.ranking = ranking
        # int8: the torch paths (evaluation, guidance's discriminator) compute in fp32 (compute_context)
        self.precision: Precision = "int8" if int8 else resolve_precision(precision, self.device)  # type: ignore[assignment]
        self.channels_last = channels_last
        self.fold_norms = fold_norms
        if fold_norms:  # inference only: the model is the predictor's from here on
            fold_batchnorm(self.model.backbone)
            if self.precision not in ("fp32", "int8"):
                store_bf16(self.model.backbone)
        if channels_last:
            use_channels_last(self.model)
        if compile:
            compile_model(self.model)
        self.runtime: Runtime = runtime
        self._onnx = None
        # runtime auto: each runtime's measured ms for one set of 9 (empty when nothing was measured).
        self.runtime_timings_ms: dict[str, float] = {}
        if runtime == "onnxruntime":
            sizes = range(MIN_IMAGES, MAX_IMAGES + 1)
            if int8:
                if checkpoint_sha256 is None:
                    raise ValueError("precision int8 needs the checkpoint's SHA-256 (PosePredictor.from_checkpoint)")
                from model.onnx_int8 import Int8Forward
                from model.onnx_runtime import SPIN_CONFIG

                self._onnx = Int8Forward(
                    self.model, torch.get_num_threads(), sizes, onnx_cache, checkpoint_sha256, SPIN_CONFIG[onnx_spin]
                )
            else:
                self._onnx = OnnxRuntimeForward(self.model, torch.get_num_threads(), sizes, onnx_cache, onnx_spin)
            if requested == "auto":
                self._keep_the_faster_runtime()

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
        onnx_cache: Path | None = None,
        onnx_spin: OnnxSpin = "off",
    ) -> PosePredictor:
        """The checkpoint's model, owned by the predictor: its frozen BatchNorms are folded into the convs."""
        model = load_checkpoint(path, device)
        temperature = read_temperature(path)
        photos_temperature = read_photos_temperature(path)
        stored = read_ranking(path)
        return cls(
            model,
            device,
            precision=precision,
            channels_last=channels_last,
            fold_norms=fold_norms,
            compile=compile,
            runtime=runtime,
            temperature=temperature,
            onnx_cache=onnx_cache,
            onnx_spin=onnx_spin,
            ranking="discriminator" if stored is None else stored.ranking,  # type: ignore[arg-type]
            candidates=None if stored is None else stored.candidates,
            photos_temperature=photos_temperature,
            checkpoint_sha256=file_sha256(path) if precision == "int8" else None,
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

    def _keep_the_faster_runtime(self) -> None:
        """runtime auto, where the CPU's flags chose ONNX Runtime: keep it only if one set of 9 runs faster on it
        than on torch, timed here (model/runtime_choice.py); else serve torch."""
        size = self.config.image_size
        generator = torch.Generator().manual_seed(0)
        images = torch.randn(1, MAX_IMAGES - 1, 3, size, size, generator=generator)
        params = torch.tensor([0.0, 0.0, 2.0]).expand(1, MAX_IMAGES - 1, 3)
        mask = torch.ones(1, MAX_IMAGES - 1, dtype=torch.bool)
        onnx = self._onnx
        assert onnx is not None
        calls = {
            "onnxruntime": lambda: onnx(images, params, mask),
            "torch": lambda: self._torch_forward(images, params, mask),
        }
        with torch.inference_mode():
            choice, self.runtime_timings_ms = faster_runtime(calls)
        timings = ", ".join(f"{name} {ms:.1f} ms" for name, ms in self.runtime_timings_ms.items())
        log.info("runtime auto: %s for a set of %d; serving %s", timings, MAX_IMAGES - 1, choice)
        if choice == "torch":
            self._onnx, self.runtime = None, "torch"

    def forward(
        self, images: torch.Tensor, crop_params: torch.Tensor, mask: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor | None]:
        """The model's forward on (B, N, 3, S, S) crops, in this predictor's precision and layout (no ranking)."""
        if mask is None:
            mask = torch.ones(images.shape[:2], dtype=torch.bool)
        if self._onnx is not None:
            return self._onnx(images, crop_params, mask)
        return self._torch_forward(images, crop_params, mask)

    def _torch_forward(
        self, images: torch.Tensor, crop_params: torch.Tensor, mask: torch.Tensor
    ) -> dict[str, torch.Tensor | None]:
        images = images.to(self.device)
        if self.channels_last:
            # (B, N, 3, S, S) has no channels-last format of its own: lay each (3, S, S) crop out as NHWC.
            flat = images.flatten(0, 1).contiguous(memory_format=torch.channels_last)
            images = flat.view(images.shape)  # views keep the NHWC strides per crop
        with self.compute():
            features = self.model.encode(images, crop_params.to(self.device), mask.to(self.device))
        with self.heads_compute():
            return self.model.heads(features.float())

    def set_temperatures(self, photos_only: Sequence[bool] | None) -> float | torch.Tensor:
        """The temperature of each set: the photos-only one where the client did not send every box (and there is
        one), else the checkpoint's; one number when they are all the same."""
        if photos_only is None or self.photos_temperature is None or not any(photos_only):
            return self.temperature
        if all(photos_only):
            return self.photos_temperature
        return torch.tensor([self.photos_temperature if only else self.temperature for only in photos_only])

    def rank(
        self,
        outputs: dict,
        mask: torch.Tensor,
        top_k: int,
        ranking: Ranking | None = None,
        temperature: float | torch.Tensor | None = None,
    ) -> list[list[ImagePoses]]:
        """The heads' outputs -> per set, per image poses and modes, in this predictor's ranking (or `ranking`), with
        that ranking's probabilities and the discriminator's at `temperature` (one, or one a set; default this
        predictor's)."""
        ranking = ranking or self.ranking
        temperature = self.temperature if temperature is None else temperature
        if ranking == "discriminator":
            return rank_hypotheses(outputs, mask, top_k, ranking, temperature=temperature)
        if self.config.predict_mixture_scale and outputs.get("pred_log_scales") is None:
            # The ONNX graph does not export the scales: MM would silently fall back to one bandwidth.
            raise ValueError(
                f"{ranking} ranking needs this model's predicted scales, which this runtime does not return"
            )
        return rank_hypotheses(outputs, mask, top_k, ranking, temperature=temperature, candidates=self.candidates)

    def prepare(self, image: Image.Image, box: BoxXYXY | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One photo -> (crop (3, S, S), crop parameters (3,)). No box: the largest centred square."""
        width, height = image.size
        square = centre_square_box(width, height) if box is None else square_box(box)
        return crop_and_resize(image, square, self.config.image_size), crop_parameters(square, width, height)

    @torch.inference_mode()
    def predict_prepared(
        self,
        sets: Sequence[tuple[torch.Tensor, torch.Tensor]],
        top_k: int = 5,
        geometry: Sequence[SetPairs] | None = None,
        photos_only: Sequence[bool] | None = None,
    ) -> list[list[ImagePoses]]:
        """Sets of prepared crops (N_b, 3, S, S) and crop parameters (N_b, 3) -> per set, per image poses.

        Crops are normalised floats, or uint8 pixels (the service's), normalised here.
        geometry: None, or per set None or its N_b items (index 0 None, then image i's FrameEvidence from every
        pair of the set, model/multiview/evidence.py, or the PairGeometry of (image 1, image i); None where the
        matches do not reach it): those sets' hypotheses are guided by their matches (model/two_view/guidance.py)
        and each image i >= 1 reports `geometry_inliers`; the other sets are ranked exactly as without geometry.
        photos_only: per set, whether some of its boxes were not the client's (found, or the centred square): those
        sets' probabilities are at photos_temperature (set_temperatures)."""
        if photos_only is not None and len(photos_only) != len(sets):
            raise ValueError(f"photos_only has {len(photos_only)} entries for {len(sets)} sets: give one per set")
        for crops, _ in sets:
            if not MIN_IMAGES <= len(crops) <= MAX_IMAGES:
                raise ValueError(f"a set needs {MIN_IMAGES}-{MAX_IMAGES} images, got {len(crops)}")
        if geometry is not None and len(geometry) != len(sets):
            raise ValueError(f"geometry has {len(geometry)} entries for {len(sets)} sets: give one (or None) per set")
        n_max = max(len(crops) for crops, _ in sets)
        size = self.config.image_size
        images = torch.empty(len(sets), n_max, 3, size, size)
        crop_params = torch.zeros(len(sets), n_max, 3)
        mask = torch.zeros(len(sets), n_max, dtype=torch.bool)
        for b, (crops, params) in enumerate(sets):
            if crops.dtype == torch.uint8:  # normalised straight into the batch: no temporaries, no second copy
                normalize_pixels_into(images[b, : len(crops)], crops)
            else:
                images[b, : len(crops)] = crops
            images[b, len(crops) :] = 0.0  # padding
            crop_params[b, : len(crops)], mask[b, : len(crops)] = params, True
        outputs = self.forward(images, crop_params, mask)
        outputs = {k: v.cpu() if torch.is_tensor(v) else v for k, v in outputs.items()}
        temperature = self.set_temperatures(photos_only)
        guided_sets = [] if geometry is None else [b for b, pairs in enumerate(geometry) if pairs is not None]
        if not guided_sets:
            return self.rank(outputs, mask, top_k, temperature=temperature)
        return self._rank_guided(outputs, mask, top_k, geometry, sets, temperature)

    def _rank_guided(
        self,
        outputs: dict,
        mask: torch.Tensor,
        top_k: int,
        geometry: Sequence[SetPairs],
        sets: Sequence[tuple[torch.Tensor, torch.Tensor]],
        temperature: float | torch.Tensor,
    ) -> list[list[ImagePoses]]:
        """predict_prepared's ranking when some set has pairs: those sets guided, the others as they were."""
        from model.two_view.guidance import evidence_support, guide  # OpenCV: only when geometry is asked for

        if "features" not in outputs:
            raise ValueError("geometry needs the fused features G, which this runtime's forward does not return")
        n_max = mask.shape[1]
        padded = []
        for b, (crops, _) in enumerate(sets):
            pairs = [] if geometry[b] is None else list(geometry[b])
            if geometry[b] is not None and len(pairs) != len(crops):
                raise ValueError(
                    f"set {b} has {len(crops)} images but {len(pairs)} geometry pairs: "
                    "give one per image (None for the first)"
                )
            padded.append(pairs + [None] * (n_max - len(pairs)))
        per_set = temperature if isinstance(temperature, float) else temperature[:, None, None]
        guided = guide(_HeadsOn(self), outputs, padded, self.geometry_settings, temperature=per_set)
        ranked = self.rank(guided, mask, top_k, guided_ranking(self.geometry_settings), temperature)
        plain = None
        if any(pairs is None for pairs in geometry) or self.ranking != "discriminator":
            # the sets and photos without geometry: exactly as without it
            plain = self.rank(outputs, mask, top_k, temperature=temperature)
        results = []
        for b, pairs in enumerate(geometry):
            if pairs is None:
                assert plain is not None
                results.append(plain[b])
                continue
            images = ranked[b] if plain is None else guided_or_plain(ranked[b], plain[b], guided["geometry_trusted"][b])
            for i in range(1, len(images)):  # 0 where the matches do not reach the photo
                pair = pairs[i]
                best = images[i].best_rotation.double().numpy()
                images[i].geometry_inliers = 0 if pair is None else evidence_support(best, pair)
            results.append(images)
        return results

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


def guided_ranking(settings: GeometrySettings) -> Ranking | None:
    """The ranking of photos the matches guide: the discriminator's guided logits, or (None) the predictor's own."""
    return "discriminator" if settings.ranking == "discriminator" else None


def guided_or_plain(guided: list[ImagePoses], plain: list[ImagePoses], trusted: torch.Tensor) -> list[ImagePoses]:
    """One set's photos: those with trusted geometry as the guided ranking ranks them, the others as without geometry
    (under a density ranking the two differ; under the discriminator's they are the same)."""
    return [guided[i] if bool(trusted[i]) else plain[i] for i in range(len(guided))]


class _HeadsOn:
    """What guide() calls of a model (its discriminator) for a predictor: guide works on CPU tensors; the
    discriminator runs on the predictor's device and in its heads' precision, its logits come back to the CPU."""

    def __init__(self, predictor: PosePredictor) -> None:
        self._predictor = predictor

    def discriminator(
        self, features: torch.Tensor, rotations: torch.Tensor, translations: torch.Tensor
    ) -> torch.Tensor:
        predictor = self._predictor
        device = predictor.device
        with predictor.heads_compute():
            logits = predictor.model.discriminator(features.to(device), rotations.to(device), translations.to(device))
        return logits.float().cpu()

"""The inference fast path: numeric precision, memory layout and threads, chosen once at start.

Each choice is backed by a before/after figure of `aden bench` (docs/performance.md):
- bf16 autocast of the backbone and the fusion transformer on CPUs with native bf16 matmuls (AMX /
  AVX512-BF16) and CUDA GPUs that have them, fp32 elsewhere (emulated bf16 is slower than fp32). The heads
  (generator and discriminator) stay fp32: the discriminator's logits of neighbouring hypotheses differ
  by less than bf16 resolves, and bf16 heads changed the top-1 hypothesis of about one image in five
  on rendered test sets ("bf16-all", kept for measurements). `aden evaluate --precision` measures what
  each choice costs in accuracy.
- channels_last for the convolutional backbone (oneDNN's preferred layout on CPUs).
- BatchNorm folded into the convolution before it (the backbone's norms are frozen: exact), and, under bf16,
  the backbone's weights stored in bf16 (what autocast would cast them to on every call: the same numbers).
- torch.inference_mode around every forward (no autograd bookkeeping); see PosePredictor.
- intra-op threads sized to the CPU quota (model/hardware.py: available_cpus).
- torch.compile, opt-in (PosePredictor(compile=True), ADEN_COMPILE): each part of the forward compiled once with
  dynamic shapes, so every batch size and N share one graph; it costs about a minute of compiling at start.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Literal

import torch
from torch import nn

from model.hardware import bf16_supported

Precision = Literal["fp32", "bf16", "bf16-all"]
PRECISION_CHOICES: tuple[str, ...] = ("auto", "fp32", "bf16", "bf16-all")


def resolve_precision(choice: str, device: str | torch.device = "cpu") -> Precision:
    """ "auto" -> bf16 where the hardware computes it natively, else fp32; the others are taken as given."""
    if choice not in PRECISION_CHOICES:
        raise ValueError(f"precision {choice!r} unknown: choose one of {', '.join(PRECISION_CHOICES)}")
    if choice != "auto":
        return choice  # type: ignore[return-value]
    kind = torch.device(device).type
    if kind == "cuda":
        return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if kind == "cpu" and bf16_supported() else "fp32"


@contextlib.contextmanager
def compute_context(precision: Precision, device: str | torch.device = "cpu") -> Iterator[None]:
    """bf16 autocast for matmuls and convolutions when `precision` is bf16 or bf16-all; nothing for fp32."""
    kind = torch.device(device).type
    if precision in ("bf16", "bf16-all"):
        with torch.autocast(device_type=kind, dtype=torch.bfloat16):
            yield
    else:
        yield


def use_channels_last(model: nn.Module) -> nn.Module:
    """Stores the 4-D (convolution) weights channels-last; inputs are converted in the predictor."""
    return model.to(memory_format=torch.channels_last)


def set_threads(threads: int | None) -> int:
    """Sets torch's intra-op threads (None: leave as is); returns the number in use."""
    if threads is not None:
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)
    return torch.get_num_threads()


def fold_batchnorm(model: nn.Module) -> int:
    """Folds every eval-mode BatchNorm2d that directly follows a Conv2d in an nn.Sequential into that conv
    (w' = w * gamma / sigma, b' = (b - mu) * gamma / sigma + beta), leaving an Identity; returns how many.

    Exact up to rounding; inference only (the BatchNorm's parameters are gone from the model afterwards).
    GroupNorm (the paper's ResNet-50, the tiny CNN) depends on the data and is never folded.
    """
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    folded = 0
    for module in list(model.modules()):
        if not isinstance(module, nn.Sequential):
            continue
        names = list(module._modules)
        for first, second in zip(names, names[1:], strict=False):
            conv, norm = module._modules[first], module._modules[second]
            if isinstance(conv, nn.Conv2d) and isinstance(norm, nn.BatchNorm2d) and not norm.training:
                module._modules[first] = fuse_conv_bn_eval(conv.eval(), norm)
                module._modules[second] = nn.Identity()
                folded += 1
    return folded


def store_bf16(module: nn.Module) -> None:
    """Convolution weights and biases stored in bf16: under bf16 autocast they are cast to exactly these values
    on every call anyway, so storing them cast saves the copies and changes no number."""
    for layer in module.modules():
        if isinstance(layer, nn.Conv2d):
            layer.to(torch.bfloat16)


COMPILED_PARTS = ("backbone", "fusion", "generator", "discriminator")


def compile_model(model: nn.Module) -> None:
    """Replaces each part of the forward by its torch.compile'd self, with dynamic shapes.

    Parts, not the whole forward: `ADen.encode` selects the real images with a boolean mask, which would
    break the graph there anyway. Dynamic shapes: the batcher makes a new (sets, images) shape for nearly
    every batch, and a graph per shape costs seconds each. Sizes 1 and 2+ still get one graph each (torch
    specialises on 1), which is why the service warms up with one set and with two.
    """
    for name in COMPILED_PARTS:
        setattr(model, name, torch.compile(getattr(model, name), dynamic=True))

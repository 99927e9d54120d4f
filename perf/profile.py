"""The served forward stage by stage (issue 32): milliseconds, FLOPs and GFLOP/s against the fp32 matmul roofline.

One set of N photos' crops through the served predictor (BatchNorms folded, channels-last, its precision): the
backbone, the fusion transformer, the generator's M hypotheses, the discriminator's M scores, and the ranking with
the modes; then the whole call as the server makes it. Each stage is timed alone on the previous stage's real
output, so the stages add up to about the whole. FLOPs count matmuls and convolutions (2 per multiply-add); the
"floor" is the time those FLOPs take at the roofline, what the hardware allows a stage at best.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from model.inference import PosePredictor
from perf.inputs import random_set
from perf.stats import count_flops, summarise_ms, time_calls


def stage_functions(predictor: PosePredictor, views: int, top_k: int = 5) -> dict[str, Callable[[], object]]:
    """Each stage of one forward as a call on the previous stage's output (computed once here)."""
    model = predictor.model
    images, params = random_set(predictor.config, views)  # (1, N, ...): one set
    mask = torch.ones(1, views, dtype=torch.bool)
    flat = images.flatten(0, 1).contiguous(memory_format=torch.channels_last if predictor.channels_last else None)
    # no_grad, not inference_mode: FLOP counting hooks the modules, and inference tensors refuse its autograd views.
    with torch.no_grad(), predictor.compute():
        features = model.backbone(flat)[None]
        fused = model.fuse(features, params, mask)
    with torch.no_grad(), predictor.heads_compute():
        hypotheses = model.generator(fused.float())
        outputs = predictor.forward(images, params, mask)

    def backbone():
        with predictor.compute():
            return model.backbone(flat)

    def fusion():
        with predictor.compute():
            return model.fuse(features, params, mask)

    def generator():
        with predictor.heads_compute():
            return model.generator(fused.float())

    def discriminator():
        with predictor.heads_compute():
            return model.score(fused.float(), hypotheses)

    def ranking():
        return predictor.rank(outputs, mask, top_k)

    def whole():
        return predictor.rank(predictor.forward(images, params, mask), mask, top_k)

    return {
        "backbone": backbone,
        "fusion": fusion,
        "generator": generator,
        "discriminator": discriminator,
        "ranking and modes": ranking,
        "whole call": whole,
    }


def profile_forward(
    predictor: PosePredictor, views: int, roofline_gflops: float, repeats: int = 15, max_seconds: float = 6.0
) -> list[dict]:
    """One row per stage: median / p90 ms, GFLOP, GFLOP/s, share of the roofline and the floor in ms."""
    rows = []
    for name, fn in stage_functions(predictor, views).items():
        with torch.no_grad():
            flops = count_flops(fn)
        with torch.inference_mode():
            samples = time_calls(fn, warmup=3, repeats=repeats, max_seconds=max_seconds)
        row = {"stage": name, "n": views, "m": predictor.config.num_hypotheses, **summarise_ms(samples)}
        row["gflop"] = flops / 1e9
        row["gflops_per_s"] = flops / (row["median_ms"] / 1000) / 1e9
        row["of_fp32_roofline"] = row["gflops_per_s"] / roofline_gflops
        row["floor_ms"] = 1000 * flops / (roofline_gflops * 1e9)
        rows.append(row)
    return rows

"""What `aden bench` measures, one function per table of docs/performance.md.

Every function returns JSON-ready rows. Models of the sweeps have random weights (the time of a forward
does not depend on them); the service reference and the fast-path ablation use the served checkpoint.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import torch

from model.aden import ADen
from model.config import ModelConfig, get_preset
from model.fast_path import set_threads
from model.grid_scoring import RotationGrid
from model.inference import PosePredictor
from perf.alternatives import onnx_runtime_forward
from perf.inputs import random_set
from perf.stats import count_flops, summarise_ms, time_alternating, time_calls

Timing = dict[str, float]


def sweep_model(config: ModelConfig) -> ADen:
    torch.manual_seed(0)
    return ADen(config.replace(pretrained_backbone=False, backbone_weights=None)).eval()


def forward_row(
    predictor: PosePredictor, views: int, repeats: int, max_seconds: float, flops: int | None = None
) -> dict:
    """Median / p90 of one forward of a set of `views` images; GFLOP/s when `flops` is given."""
    images, params = random_set(predictor.config, views)
    with torch.inference_mode():
        samples = time_calls(lambda: predictor.forward(images, params), repeats=repeats, max_seconds=max_seconds)
    row: dict = {"n": views, "m": predictor.config.num_hypotheses, "precision": predictor.precision}
    row.update(summarise_ms(samples))
    row["images_per_s"] = views / (row["median_ms"] / 1000)
    if flops is not None:
        row["gflop"] = flops / 1e9
        row["gflops_per_s"] = flops / (row["median_ms"] / 1000) / 1e9
    return row


def model_flops(model: ADen, views: int) -> int:
    """FLOPs of one fp32 forward of a set of `views` images (matmuls and convolutions)."""
    images, params = random_set(model.config, views)
    with torch.no_grad():
        return count_flops(lambda: model(images, params))


def forward_sweeps(
    preset: str,
    n_values: Sequence[int],
    m_values: Sequence[int],
    precisions: Sequence[str],
    repeats: int,
    max_seconds: float,
    roofline: dict[str, float],
    n_for_m: int = 9,
) -> list[dict]:
    """Forward latency vs N (at the preset's M) and vs M (at N = n_for_m), per precision; GFLOP/s and its
    ratio to the matmul roofline (GFLOP/s of the same precision, measured in the same run)."""
    base = get_preset(preset).model
    rows = []
    configs = [("n", base, n) for n in n_values] + [("m", base.replace(num_hypotheses=m), n_for_m) for m in m_values]
    models: dict[int, ADen] = {}
    for sweep, config, views in configs:
        model = models.setdefault(config.num_hypotheses, sweep_model(config))
        flops = model_flops(model, views)
        for precision in precisions:
            predictor = PosePredictor(copy.deepcopy(model), precision=precision, channels_last=True, fold_norms=True)
            row = {"preset": preset, "sweep": sweep, **forward_row(predictor, views, repeats, max_seconds, flops)}
            # bf16 mixes a bf16 backbone with fp32 heads: its GFLOP/s is compared with both ceilings.
            row["of_fp32_roofline"] = row["gflops_per_s"] / roofline["fp32"]
            if "bf16" in roofline:  # timed only where bf16 is native or asked for
                row["of_bf16_roofline"] = row["gflops_per_s"] / roofline["bf16"]
            rows.append(row)
    return rows


def head_cost(
    preset: str, views: int, precision: str, grid_size: int, repeats: int, max_seconds: float, chunk: int = 4096
) -> dict:
    """ADen's generator + discriminator (the preset's M) against the grid baseline scoring `grid_size`
    rotations with the same discriminator, on the same fused features of one set of `views` images."""
    model = sweep_model(get_preset(preset).model)
    predictor = PosePredictor(model, precision=precision)
    images, params = random_set(model.config, views)
    mask = torch.ones(1, views, dtype=torch.bool)
    grid = RotationGrid(grid_size, chunk=chunk)
    with torch.inference_mode():
        with predictor.compute():
            features = model.encode(images, params, mask).float()
        with predictor.heads_compute():
            heads = time_calls(lambda: model.heads(features), repeats=repeats, max_seconds=max_seconds)
            scored = time_calls(lambda: grid.heads(model, features), warmup=1, repeats=2, max_seconds=max_seconds)
    aden, baseline = summarise_ms(heads), summarise_ms(scored)
    return {
        "preset": preset,
        "n": views,
        "precision": predictor.precision,
        "heads_precision": "bf16" if predictor.precision == "bf16-all" else "fp32",
        "m": model.config.num_hypotheses,
        "grid_size": grid_size,
        "aden_heads": aden,
        "grid": baseline,
        "grid_over_aden": baseline["median_ms"] / aden["median_ms"],
    }


def preprocess_rows(sizes: dict[str, bytes], image_size: int, repeats: int, max_seconds: float) -> list[dict]:
    """Decode + crop + resize of one JPEG, timed in a thread set up as the service's decode threads are
    (service/decode_threads.py): the service's path (draft-mode decode to a uint8 crop resized by torch,
    service/decoding.py); the draft decode with Pillow's crop and resize (before torch's); the service's
    path with the ImageNet normalisation in the decode thread (before it moved to the model's thread); a
    full-resolution decode followed by Pillow's crop and resize (the path without the reduction); and the
    draft decode alone, nothing after it: the floor of the service's path. The paths alternate call by call."""
    from service.decode_threads import init_decode_thread

    with ThreadPoolExecutor(1, initializer=init_decode_thread, initargs=(0,)) as decode_thread:
        return decode_thread.submit(_preprocess_rows, sizes, image_size, repeats, max_seconds).result()


def _preprocess_rows(sizes: dict[str, bytes], image_size: int, repeats: int, max_seconds: float) -> list[dict]:
    import io
    import math

    from PIL import Image

    from model.preprocess import centre_square_box, crop_and_resize_pixels, normalize, pixels_chw
    from service.decoding import prepare_image

    def full_decode(data: bytes) -> object:
        image = Image.open(io.BytesIO(data))
        image.load()
        return crop_and_resize_pixels(image, centre_square_box(*image.size), image_size)

    def draft_decode_only(data: bytes) -> object:
        image = Image.open(io.BytesIO(data))
        scale = image_size / min(image.size)
        image.draft(image.mode, (math.ceil(image.width * scale), math.ceil(image.height * scale)))
        image.load()
        return image

    def draft_decode_pillow_resize(data: bytes) -> object:
        image = draft_decode_only(data)
        return pixels_chw(crop_and_resize_pixels(image, centre_square_box(*image.size), image_size))

    rows = []
    for label, data in sizes.items():
        paths: dict[str, Callable[[], object]] = {
            "service (draft decode, torch's crop and resize)": lambda d=data: prepare_image(
                d, None, image_size, 10**9, 0
            ),
            "draft decode + Pillow's crop and resize (before)": lambda d=data: draft_decode_pillow_resize(d),
            "service + normalisation in the decode thread (before)": lambda d=data: normalize(
                prepare_image(d, None, image_size, 10**9, 0)[0].permute(1, 2, 0).numpy()
            ),
            "full decode": lambda d=data: full_decode(d),
            "draft decode alone (the floor)": lambda d=data: draft_decode_only(d),
        }
        samples = time_alternating(paths, repeats=repeats, max_seconds=max_seconds)
        for path, seconds in samples.items():
            rows.append({"size": label, "bytes": len(data), "path": path, "image_size": image_size})
            rows[-1].update(summarise_ms(seconds))
    return rows


def service_reference(
    predictor: PosePredictor, jpegs: Sequence[bytes], workers: int, repeats: int, max_seconds: float, max_sets: int
) -> dict:
    """What one request costs the server without any transport: the request's JPEGs decoded in a pool of
    `workers` threads set up as service/engine.py's (at the model's priority), then one model call with
    ranking (predict_prepared).

    Also the raw model's throughput with 1..max_sets such sets per call: the ceiling of the service.
    """
    from model.preprocess import stack_crops
    from service.decode_threads import init_decode_thread
    from service.decoding import prepare_image

    size = predictor.config.image_size
    pool = ThreadPoolExecutor(workers, initializer=init_decode_thread, initargs=(0,))  # the service's, at nice 0

    def preprocess() -> tuple[torch.Tensor, torch.Tensor]:
        futures = [pool.submit(prepare_image, data, None, size, 10**9, i) for i, data in enumerate(jpegs)]
        prepared = [f.result() for f in futures]
        return stack_crops([p.crop for p in prepared]), stack_crops([p.params for p in prepared])

    crops, params = preprocess()
    try:
        # Round-robin: this shared host's speed moves within a minute, and a slow stretch then hits all three
        # alike instead of one (measured: one run's forward alone 74.5 ms median against 54.6 ms for the same
        # call a minute later, timed one after the other).
        samples = time_alternating(
            {
                "preprocess": preprocess,
                "forward": lambda: predictor.predict_prepared([(crops, params)]),
                "preprocess_plus_forward": lambda: predictor.predict_prepared([preprocess()]),
            },
            repeats=repeats,
            max_seconds=max_seconds,
        )
        pre, forward, both = (summarise_ms(samples[k]) for k in ("preprocess", "forward", "preprocess_plus_forward"))
    finally:
        pool.shutdown()
    throughput = []
    for sets in range(1, max_sets + 1):
        timing = summarise_ms(
            time_calls(
                lambda s=sets: predictor.predict_prepared([(crops, params)] * s),
                repeats=repeats,
                max_seconds=max_seconds,
            )
        )
        images = sets * len(jpegs)
        throughput.append(
            {"sets": sets, "images": images, **timing, "images_per_s": images / (timing["median_ms"] / 1000)}
        )
    return {
        "views": len(jpegs),
        "jpeg_bytes": [len(d) for d in jpegs],
        "workers": workers,
        "precision": predictor.precision,
        "channels_last": predictor.channels_last,
        "preprocess": pre,
        "forward": forward,
        "preprocess_plus_forward": both,
        "throughput": throughput,
    }


def fast_path_ablation(
    checkpoint_model: Callable[[], ADen],
    views: int,
    repeats: int,
    max_seconds: float,
    threads: int,
    compile: bool,
    onnx: bool = False,
    bf16_native: bool = True,
) -> list[dict]:
    """One change at a time on the served model, 9 images: each row's median against the first row's.

    The adopted torch path: inference_mode, factored heads, channels_last, BatchNorm folded, threads = the CPU
    quota, and where the CPU has native bf16 (bf16_native) bf16 autocast of the backbone and fusion with
    bf16-stored conv weights (heads in fp32). Without it the bf16 rows are left out (emulated bf16 runs 20-400x
    slower, and nothing serves it) and ONNX Runtime's row is the service's default (runtime auto).
    """
    rows: list[dict] = []

    def measure_call(name: str, make_call: Callable[[], Callable[[], object]], n_threads: int = threads) -> None:
        set_threads(n_threads)
        try:
            started = time.perf_counter()
            call = make_call()  # the predictor: folding, an ONNX export and its session
            setup_s = time.perf_counter() - started
            started = time.perf_counter()
            call()  # the first call: compilation, oneDNN primitive creation
            first_s = time.perf_counter() - started
            samples = time_calls(call, repeats=repeats, max_seconds=max_seconds)
            row = {"name": name, "threads": n_threads, "setup_s": setup_s, "first_call_s": first_s}
            row.update(summarise_ms(samples))
        except Exception as error:  # an option this torch / CPU / install cannot run is reported, not fatal
            row = {"name": name, "threads": n_threads, "error": f"{type(error).__name__}: {error}"[:300]}
        finally:
            set_threads(threads)
        rows.append(row)

    def measure(name: str, make: Callable[[], PosePredictor], grad_mode: str = "inference", n_threads: int = threads):
        def make_call() -> Callable[[], object]:
            predictor = make()
            images, params = random_set(predictor.config, views)
            context = torch.inference_mode if grad_mode == "inference" else torch.no_grad

            def call() -> object:
                with context():
                    return predictor.forward(images, params)

            return call

        measure_call(name, make_call, n_threads)

    def plain_heads(model: ADen) -> ADen:
        model.generator.factored = model.discriminator.folded = False
        return model

    def mk(
        precision: str = "fp32", channels_last: bool = False, plain: bool = False, fold: bool = False
    ) -> Callable[[], PosePredictor]:
        def make() -> PosePredictor:
            model = checkpoint_model()
            model = plain_heads(model) if plain else model
            return PosePredictor(model, precision=precision, channels_last=channels_last, fold_norms=fold)

        return make

    precision = "bf16" if bf16_native else "fp32"
    adopted = mk(precision, channels_last=True, fold=True)
    measure("before: fp32, NCHW, plain heads, no_grad", mk(plain=True), grad_mode="no_grad")
    measure("+ inference_mode", mk(plain=True))
    measure("+ factored heads (exact)", mk())
    measure("+ channels_last", mk(channels_last=True))
    if bf16_native:
        measure("+ BatchNorm folded into the convs (exact)", mk(channels_last=True, fold=True))
        measure("+ bf16 backbone and fusion, bf16-stored conv weights (adopted)", adopted)
        measure("adopted without folding (autocast casts the weights every call)", mk("bf16", channels_last=True))
        measure("adopted, NCHW", mk("bf16", fold=True))
        measure("bf16 everywhere, heads too (not adopted: ranking)", mk("bf16-all", channels_last=True, fold=True))
    else:
        measure("+ BatchNorm folded into the convs (exact; the torch path, adopted)", adopted)
    if threads > 1:
        measure("adopted, 1 thread", adopted, n_threads=1)
    measure("adopted, input 128 px (needs retraining)", lambda: _smaller_input(checkpoint_model(), 128, precision))
    if compile:
        measure(
            "adopted + torch.compile, dynamic shapes (opt-in: ADEN_COMPILE)",
            lambda: _compiled(checkpoint_model(), precision),
        )
    if onnx:
        role = "opt-in: ADEN_RUNTIME=onnxruntime" if bf16_native else "the service's default here: runtime auto"
        measure_call(
            f"ONNX Runtime, fp32, whole forward ({role})", lambda: onnx_runtime_forward(checkpoint_model(), views)
        )
    baseline = rows[0].get("median_ms")
    for row in rows:
        if baseline and "median_ms" in row:
            row["speedup"] = baseline / row["median_ms"]
    return rows


def _smaller_input(model: ADen, size: int, precision: str) -> PosePredictor:
    """The same network fed size x size crops: faster, but the checkpoint was trained at its own size, so
    this row is a figure of the option, not an adopted setting (it would need retraining and re-evaluation)."""
    model.config = model.config.replace(image_size=size)
    return PosePredictor(model, precision=precision, channels_last=True, fold_norms=True)


def _compiled(model: ADen, precision: str) -> PosePredictor:
    """The adopted path, each part torch.compile'd with dynamic shapes (model/fast_path.py: compile_model)."""
    return PosePredictor(model, precision=precision, channels_last=True, fold_norms=True, compile=True)

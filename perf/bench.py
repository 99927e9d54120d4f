"""`aden bench`: model forward latency vs N and M (fp32, bf16) per preset, GFLOP/s against a matmul roofline,
head cost against the grid baseline, JPEG preprocessing, the fast path's before/after, and the service reference.

Writes one JSON (`--out`); `aden perf-report` renders docs/performance.md from it and from `aden loadtest` JSON.
Everything is measured in one process, one after another, so ratios compare figures of the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import torch

from model.checkpoint import SHIPPED_CHECKPOINT, load_checkpoint, read_ranking
from model.config import PRESETS
from model.fast_path import PRECISION_CHOICES, set_threads
from model.hardware import available_cpus, bf16_supported, cgroup_cpu_quota, cpu_flags, cpu_name, describe_hardware
from model.inference import RUNTIMES, PosePredictor
from model.onnx_runtime import default_cache_dir
from model.portable_paths import portable
from perf import alternatives, contention, ort_options, ort_profile, photos, profile, suites
from perf.stats import matmul_roofline

DEFAULT_N = list(range(2, 11))
DEFAULT_M = [50, 100, 250, 500, 1000]


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("runs/bench/bench.json"), help="results JSON")
    parser.add_argument("--presets", nargs="+", choices=sorted(PRESETS), default=["cpu", "tiny", "paper"])
    parser.add_argument("--n", type=int, nargs="+", default=DEFAULT_N, help="set sizes of the N sweep (2..10)")
    parser.add_argument("--m", type=int, nargs="+", default=DEFAULT_M, help="hypotheses M of the M sweep (at N=9)")
    parser.add_argument(
        "--precisions",
        nargs="+",
        choices=("fp32", "bf16", "bf16-all"),
        default=None,
        help="bf16: backbone and fusion in bf16, heads fp32 (served); bf16-all: heads too. Default: all three where "
        "the CPU has native bf16 (AMX or AVX512-BF16), else fp32 alone (emulated bf16 runs about 400x slower)",
    )
    parser.add_argument("--repeats", type=int, default=15, help="timed calls per configuration (after warm-up)")
    parser.add_argument("--max-seconds", type=float, default=4.0, help="time cap per configuration")
    parser.add_argument(
        "--paper-repeats", type=int, default=3, help="timed calls per configuration of the paper preset (slow on CPUs)"
    )
    parser.add_argument("--grid-size", type=int, default=500_000, help="rotations of the grid baseline")
    parser.add_argument("--head-views", type=int, default=2, help="images of the set whose heads are compared")
    parser.add_argument("--head-preset", choices=sorted(PRESETS), default="cpu", help="preset of the heads comparison")
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT, help="the served model")
    parser.add_argument("--service-precision", choices=PRECISION_CHOICES, default="auto", help="as `aden serve`")
    parser.add_argument(
        "--service-runtime", choices=RUNTIMES, default="auto", help="as `aden serve` (the service reference's runtime)"
    )
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: the CPU quota)")
    parser.add_argument("--views", type=int, default=9, help="images per request of the service reference")
    parser.add_argument("--max-sets", type=int, default=3, help="sets per model call of the throughput table")
    parser.add_argument(
        "--service-repeats",
        type=int,
        default=60,
        help="alternated rounds of the service reference (its median is the served-forward goal's figure: this host's "
        "speed moves within a minute, and 15 rounds' medians were measured 25 ms apart)",
    )
    parser.add_argument(
        "--compile", action="store_true", help="also measure torch.compile (ADEN_COMPILE; about a minute to compile)"
    )
    parser.add_argument(
        "--onnx", action="store_true", help="also measure ONNX Runtime (needs `pip install -e .[bench]`)"
    )
    parser.add_argument("--roofline-size", type=int, default=2048, help="side of the roofline's square matmul")
    parser.add_argument("--large-jpeg", default="4000x3000", help="the large photo's size (12 MP)")
    parser.add_argument(
        "--skip",
        nargs="*",
        default=[],
        choices=("sweeps", "heads", "preprocess", "fast_path", "profile", "service", "contention"),
        help="sections to leave out",
    )


HEAVY_COMMANDS = ("aden train", "aden evaluate", "aden bench", "aden loadtest", "pytest", "model.cli serve")


def heavy_processes() -> list[str]:
    """Other processes of this project that would load the CPU (training, evaluation, another benchmark)."""
    found, me = [], {os.getpid(), os.getppid()}
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            if int(entry.name) in me:
                continue
            words = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").split()
        except (OSError, ValueError):
            continue
        line = " ".join(Path(w).name if i == 1 else w for i, w in enumerate(words))
        hit = next((c for c in HEAVY_COMMANDS if c in line), None)
        if hit:
            found.append(f"{hit} (pid {entry.name})")
    return sorted(found)


def host_speed_probe_ms(steps: int = 1_000_000, repeats: int = 3) -> float:
    """The median time of a fixed single-threaded pure-Python loop, in ms: how fast this host runs right now.
    A shared host can run a whole benchmark 1.5x slower than an hour earlier with no load or steal time showing
    in this machine (seen on the 2-core AMD host), so each run records it at its start and end."""
    times = []
    for _ in range(repeats):
        started, total = time.perf_counter(), 0
        for step in range(steps):
            total += step
        times.append(time.perf_counter() - started)
    return round(1000 * sorted(times)[repeats // 2], 1)


def machine_facts(threads: int) -> dict:
    flags = cpu_flags()
    return {
        "hardware": describe_hardware(),
        "cpu": cpu_name(),
        "affinity_cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "cgroup_cpu_quota": cgroup_cpu_quota(),
        "available_cpus": available_cpus(),
        "torch_threads": threads,
        "bf16_native": bf16_supported(),
        "cpu_flags": sorted(flags & {"amx_bf16", "amx_tile", "amx_int8", "avx512_bf16", "avx512f", "avx2"}),
        "torch": torch.__version__,
        "python": sys.version.split()[0],
        "load_average_at_start": [round(x, 2) for x in os.getloadavg()],
        "other_heavy_processes": heavy_processes(),
    }


def parse_size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError as error:
        raise SystemExit(f"error: size {text!r} must be WIDTHxHEIGHT, e.g. 4000x3000") from error
    return width, height


def run(args: argparse.Namespace) -> int:
    started = time.time()
    threads = set_threads(args.threads or available_cpus())
    torch.manual_seed(0)
    results: dict = {
        "meta": {
            "command": portable("aden " + " ".join(sys.argv[1:])),
            "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            **machine_facts(threads),
        }
    }

    def log(message: str) -> None:
        print(f"[bench {time.time() - started:6.1f} s] {message}", flush=True)

    native_bf16 = bf16_supported()
    if args.precisions is None:
        args.precisions = ["fp32", "bf16", "bf16-all"] if native_bf16 else ["fp32"]
    results["meta"]["precisions"] = args.precisions
    log("roofline")
    # Emulated bf16 is timed only when asked for (--precisions): on an AVX2-only CPU one matmul takes minutes.
    timed = [("fp32", torch.float32)] + ([("bf16", torch.bfloat16)] if native_bf16 or "bf16" in args.precisions else [])
    results["roofline"] = {name: matmul_roofline(dtype, args.roofline_size) for name, dtype in timed}
    peaks = {name: r["gflops_best"] for name, r in results["roofline"].items()}

    if "sweeps" not in args.skip:
        results["forward"] = []
        for preset in args.presets:
            log(f"forward sweeps: {preset}")
            repeats = args.paper_repeats if preset == "paper" else args.repeats
            results["forward"] += suites.forward_sweeps(
                preset, args.n, args.m, args.precisions, repeats, args.max_seconds, peaks
            )

    if "heads" not in args.skip:
        log("heads vs grid")
        head_precisions = [p for p in args.precisions if p != "bf16"]  # bf16 runs its heads in fp32
        results["heads"] = [
            suites.head_cost(
                args.head_preset, args.head_views, precision, args.grid_size, args.repeats, 4 * args.max_seconds
            )
            for precision in head_precisions
        ]

    served = load_checkpoint(args.checkpoint) if args.checkpoint.is_file() else None
    image_size = served.config.image_size if served is not None else 160
    if "preprocess" not in args.skip:
        log("preprocessing")
        large = parse_size(args.large_jpeg)
        sizes = {
            "640x480": photos.jpeg_views(1, 640, 480)[0],
            f"{large[0]}x{large[1]}": photos.jpeg_views(1, *large)[0],
        }
        results["preprocess"] = suites.preprocess_rows(sizes, image_size, args.repeats, args.max_seconds)

    if served is None and {"fast_path", "profile", "service", "contention"} - set(args.skip):
        raise SystemExit(f"error: checkpoint {args.checkpoint} not found (needed for the fast path and the service)")
    if "fast_path" not in args.skip:
        log("fast path ablation")
        results["fast_path"] = suites.fast_path_ablation(
            lambda: load_checkpoint(args.checkpoint),
            args.views,
            args.repeats,
            args.max_seconds,
            threads,
            args.compile,
            args.onnx,
            bf16_native=native_bf16,
        )
    if args.compile and "fast_path" not in args.skip:
        log("torch.compile against the adopted path, N sweep")
        results["compiled_forward"] = alternatives.compiled_forward(
            lambda: load_checkpoint(args.checkpoint), args.n, args.repeats, args.max_seconds
        )
    if args.onnx and "fast_path" not in args.skip:
        log("ONNX Runtime options against the served session")
        results["ort_options"] = ort_options.ort_options(
            load_checkpoint(args.checkpoint), args.views, threads, args.repeats, args.max_seconds
        )
    # The runtime `aden serve` runs (auto: onnxruntime on a CPU without native bf16), its graphs cached where the
    # server keeps them. The stage-by-stage profile times torch's modules; with --onnx, ORT's profiler the graph's.
    served_runtime = {"runtime": args.service_runtime, "onnx_cache": default_cache_dir(args.checkpoint)}
    # The served ranking too: MM at its candidates costs more than the discriminator's top-k.
    stored = read_ranking(args.checkpoint) if served is not None else None
    if stored is not None:
        served_runtime.update(ranking=stored.ranking, candidates=stored.candidates)
    if "profile" not in args.skip:
        log("the served forward, stage by stage")
        predictor = PosePredictor(served, precision=args.service_precision, channels_last=True, fold_norms=True)
        results["profile"] = profile.profile_forward(
            predictor, args.views, peaks["fp32"], args.repeats, args.max_seconds
        )
        if args.onnx:  # the graph the service runs on such a CPU, by ORT's own profiler
            log("the served ONNX graph, stage by stage")
            results["ort_profile"] = ort_profile.profile_graph(
                load_checkpoint(args.checkpoint),
                args.views,
                threads,
                {row["stage"]: row["gflop"] for row in results["profile"]},
                peaks["fp32"],
            )
    if "service" not in args.skip:
        log("service reference")
        predictor = PosePredictor(
            served, precision=args.service_precision, channels_last=True, fold_norms=True, **served_runtime
        )
        jpegs = photos.jpeg_views(args.views, 640, 480)
        results["service_reference"] = {
            "checkpoint": str(args.checkpoint),
            "preset": predictor.config.name,
            "ranking": predictor.ranking,
            "candidates": predictor.candidates,
            "runtime": predictor.runtime,
            "runtime_timings_ms": predictor.runtime_timings_ms,  # runtime auto's measured choice, if it made one
            **suites.service_reference(
                predictor, jpegs, available_cpus(), args.service_repeats, 4 * args.max_seconds, args.max_sets
            ),
        }

    if "contention" not in args.skip:
        log("contention: the model call beside decoding")
        predictor = PosePredictor(
            served, precision=args.service_precision, channels_last=True, fold_norms=True, **served_runtime
        )
        results["contention"] = contention.contention(
            predictor,
            photos.jpeg_views(args.views, 640, 480),
            args.max_sets,
            available_cpus(),
            args.repeats,
            args.max_seconds,
        )

    results["meta"]["load_average_at_end"] = [round(x, 2) for x in os.getloadavg()]
    results["meta"]["other_heavy_processes_at_end"] = heavy_processes()
    results["meta"]["seconds"] = round(time.time() - started, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    log(f"wrote {args.out}")
    return 0

"""`aden loadtest`: Triton perf_analyzer's report for our API, over REST or gRPC, with real JPEG photos.

    aden loadtest --url http://127.0.0.1:8000 --concurrency 1 2 4 8 16 32 --rates 5 10 --out runs/lt/rest.json
    aden loadtest --grpc 127.0.0.1:50051 --metrics-url http://127.0.0.1:8000 ...
    aden loadtest --serve --transport both ...      # starts `aden serve` on loopback for the run

Per level: sets/s, images/s, p50/p90/p95/p99 latency, errors by status, and the server-side split
(queue, preprocess, inference, batch sizes) from the difference of /metrics before and after the level.
Writes JSON (`--out`) and CSV beside it (one row per transport and level).
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import json
import os
import shlex
import sys
import time
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path

import httpx

from model.hardware import describe_hardware
from model.portable_paths import portable
from perf import load, server_metrics
from perf.local_servers import PEERS, LocalServer
from service.client import AsyncGrpcClient, AsyncRestClient


def configure(parser: argparse.ArgumentParser) -> None:
    target = parser.add_argument_group("target")
    target.add_argument("--url", default=None, help="REST base url (default with --serve: the started server)")
    target.add_argument("--grpc", default=None, help="gRPC host:port (default with --serve: the started server)")
    target.add_argument("--metrics-url", default=None, help="where /metrics is (default: --url)")
    target.add_argument("--transport", choices=("rest", "grpc", "both"), default="rest")
    target.add_argument("--api-key", default=os.environ.get("ADEN_LOADTEST_API_KEY"), help="or ADEN_LOADTEST_API_KEY")
    target.add_argument("--serve", action="store_true", help="start `aden serve` on loopback for the run")
    target.add_argument("--serve-args", default="", help="extra `aden serve` flags with --serve, e.g. '--threads 2'")
    target.add_argument(
        "--peer",
        choices=PEERS,
        default=None,
        help="with --serve: also the same model served by this peer, alternated with `aden serve` (perf/peer.py)",
    )
    target.add_argument("--rounds", type=int, default=1, help="with --peer: rounds of (aden serve, peer)")
    levels = parser.add_argument_group("levels")
    levels.add_argument("--concurrency", type=int, nargs="*", default=[1, 2, 4, 8, 16, 32], help="closed-loop levels")
    levels.add_argument("--rates", type=float, nargs="*", default=[], help="open-loop levels, requests (sets) per s")
    levels.add_argument("--arrivals", choices=("poisson", "constant"), default="poisson", help="open-loop schedule")
    levels.add_argument("--requests", type=int, default=200, help="at most this many requests per level")
    levels.add_argument("--duration", type=float, default=10.0, help="at most this many seconds per level")
    levels.add_argument("--warmup", type=int, default=4, help="unrecorded requests before each level")
    levels.add_argument(
        "--reference-at",
        type=int,
        nargs="*",
        default=[],
        help="with --serve: closed-loop levels (concurrencies) timed against the served model in this process, "
        "measured just before and after the level (perf/reference.py)",
    )
    levels.add_argument("--max-outstanding", type=int, default=256, help="open loop: unanswered requests at most")
    payload = parser.add_argument_group("payload")
    payload.add_argument("--images", type=Path, nargs="*", default=None, help="photos to send (default: generated)")
    payload.add_argument("--views", default="9", help="images per request: N, or a range A-B (e.g. 2-10)")
    payload.add_argument("--size", default="640x480", help="generated photos' WIDTHxHEIGHT")
    payload.add_argument(
        "--photos",
        choices=("different", "stereo"),
        default="different",
        help="generated photos: views of different photographs, or the stereo pair's two in turn (they overlap: "
        "geometry=on finds trusted pairs)",
    )
    payload.add_argument("--top-k", type=int, default=5)
    payload.add_argument("--geometry", choices=("off", "on"), default="off", help="the requests' geometry switch")
    parser.add_argument(
        "--alternate-geometry",
        action="store_true",
        help="with --rounds: each round runs the levels with geometry off, then on, against the same server",
    )
    payload.add_argument("--timeout", type=float, default=30.0, help="each request's deadline, seconds")
    parser.add_argument("--out", type=Path, default=Path("runs/loadtest/loadtest.json"), help="JSON (CSV beside it)")
    parser.add_argument("--seed", type=int, default=0)


def view_counts(text: str) -> list[int]:
    """'9' -> [9]; '2-10' -> [2, ..., 10] (requests cycle through them)."""
    low, _, high = text.partition("-")
    counts = list(range(int(low), int(high or low) + 1))
    if not counts or counts[0] < 2 or counts[-1] > 10:
        raise SystemExit(f"error: --views {text!r}: a request holds 2-10 images")
    return counts


def build_payloads(args: argparse.Namespace) -> list[list[bytes]]:
    counts = view_counts(args.views)
    if args.images:
        pool = [path.read_bytes() for path in args.images]
    else:
        from perf.photos import jpeg_views, stereo_views

        width, height = (int(v) for v in args.size.lower().split("x"))
        if args.photos == "stereo":
            pool = stereo_views(max(counts), width, height)
        else:
            pool = jpeg_views(max(counts), width, height, seed=args.seed)
    if len(pool) < 2:
        raise SystemExit("error: give at least 2 photos")
    return [[pool[(start + i) % len(pool)] for i in range(n)] for start, n in enumerate(counts)]


def _client(transport: str, url: str | None, target: str | None, args: argparse.Namespace, concurrency: int):
    key = {"X-API-Key": args.api_key} if args.api_key else {}
    if transport == "grpc":
        if not target:
            raise SystemExit("error: --transport grpc needs --grpc HOST:PORT (or --serve)")
        return AsyncGrpcClient(target, timeout_s=args.timeout + 5, metadata={k.lower(): v for k, v in key.items()})
    if not url:
        raise SystemExit("error: --transport rest needs --url (or --serve)")
    limits = httpx.Limits(max_connections=concurrency + 8, max_keepalive_connections=concurrency + 8)
    return AsyncRestClient(url, timeout_s=args.timeout + 5, headers=key, limits=limits)


async def run_transport(
    transport: str, url: str | None, target: str | None, metrics_url: str | None, args, payloads, reference=None
) -> list[dict]:
    levels = [("closed", c) for c in args.concurrency] + [("open", r) for r in args.rates]
    widest = max([*args.concurrency, args.max_outstanding if args.rates else 1])
    client = _client(transport, url, target, args, int(widest))
    headers = {"X-API-Key": args.api_key} if args.api_key else {}
    rows = []
    async with client, httpx.AsyncClient() as scraper:

        async def send(images):
            geometry = args.geometry == "on"
            return await client.estimate(list(images), top_k=args.top_k, timeout_s=args.timeout, geometry=geometry)

        for mode, value in levels:
            if args.warmup:
                await load.closed_loop(send, payloads, max(1, min(int(value), args.warmup)), args.warmup, args.duration)
            referenced = reference is not None and mode == "closed" and int(value) in args.reference_at
            max_sets = max(1, reference.settings.max_batch_images // len(payloads[0])) if referenced else 0
            reference_before = reference.measure(max_sets) if referenced else None
            before = await scrape(scraper, metrics_url, headers)
            cpu_before, started = time.process_time(), time.monotonic()
            if mode == "closed":
                samples = await load.closed_loop(send, payloads, int(value), args.requests, args.duration)
            else:
                samples = await load.open_loop(
                    send,
                    payloads,
                    value,
                    args.requests,
                    args.duration,
                    args.arrivals,
                    args.max_outstanding,
                    seed=args.seed,
                )
            wall = time.monotonic() - started
            client_cpu = time.process_time() - cpu_before
            after = await scrape(scraper, metrics_url, headers)
            row = {"transport": transport, "mode": mode, "concurrency" if mode == "closed" else "rate": value}
            row.update(load.summarise(samples, wall))
            row["client_cpu_s_per_request"] = client_cpu / max(1, len(samples))
            if before is not None and after is not None:
                row["server"] = server_metrics.split(server_metrics.delta(before, after), transport)
            if referenced:
                row["reference"] = {"before": reference_before, "after": reference.measure(max_sets)}
            rows.append(row)
            print(_line(row), flush=True)
    return rows


async def scrape(client: httpx.AsyncClient, metrics_url: str | None, headers) -> server_metrics.Samples | None:
    if not metrics_url:
        return None
    return await server_metrics.scrape(client, metrics_url.rstrip("/") + "/metrics", headers)


def _line(row: dict) -> str:
    level = f"c={row['concurrency']}" if row["mode"] == "closed" else f"rate={row['rate']}/s"
    lat = row["latency_ms"]
    errors = ",".join(f"{k}:{v}" for k, v in row["errors"].items()) or "none"
    server = row.get("server", {})
    split = ""
    if server:
        split = (
            f" | server queue {server['queue']['mean_ms']:.1f} pre {server['preprocess']['mean_ms']:.1f} "
            f"infer/batch {server['inference_per_batch']['mean_ms']:.1f} ms, "
            f"batch {server['mean_batch_images']:.1f} img"
        )
    return (
        f"{row['transport']:4} {level:>10}: {row['sets_per_s']:6.2f} sets/s {row['images_per_s']:7.1f} img/s "
        f"p50 {lat['p50']:7.1f} p90 {lat['p90']:7.1f} p95 {lat['p95']:7.1f} p99 {lat['p99']:7.1f} ms "
        f"errors {errors}{split}"
    )


CSV_FIELDS = [
    "transport", "mode", "level", "requests", "ok", "errors", "wall_s", "sets_per_s", "images_per_s",
    "p50_ms", "p90_ms", "p95_ms", "p99_ms", "mean_ms", "server_queue_mean_ms", "server_preprocess_mean_ms",
    "server_inference_per_batch_mean_ms", "server_mean_batch_images", "client_cpu_s_per_request",
]  # fmt: skip


def csv_rows(rows: Sequence[dict]) -> list[dict]:
    out = []
    for row in rows:
        server = row.get("server", {})
        lat = row["latency_ms"]
        out.append(
            {
                "transport": row["transport"],
                "mode": row["mode"],
                "level": row.get("concurrency", row.get("rate")),
                "requests": row["requests"],
                "ok": row["ok"],
                "errors": ";".join(f"{k}={v}" for k, v in row["errors"].items()),
                "wall_s": round(row["wall_s"], 3),
                "sets_per_s": round(row["sets_per_s"], 3),
                "images_per_s": round(row["images_per_s"], 2),
                **{f"p{q}_ms": round(lat[f"p{q}"], 2) for q in (50, 90, 95, 99)},
                "mean_ms": round(lat["mean"], 2),
                "server_queue_mean_ms": round(server.get("queue", {}).get("mean_ms", float("nan")), 2),
                "server_preprocess_mean_ms": round(server.get("preprocess", {}).get("mean_ms", float("nan")), 2),
                "server_inference_per_batch_mean_ms": round(
                    server.get("inference_per_batch", {}).get("mean_ms", float("nan")), 2
                ),
                "server_mean_batch_images": round(server.get("mean_batch_images", float("nan")), 2),
                "client_cpu_s_per_request": round(row["client_cpu_s_per_request"], 4),
            }
        )
    return out


def run(args: argparse.Namespace) -> int:
    if args.requests < 1 or args.duration <= 0:
        raise SystemExit("error: --requests must be >= 1 and --duration > 0")
    if not args.concurrency and not args.rates:
        raise SystemExit("error: give --concurrency levels, --rates, or both")
    payloads = build_payloads(args)
    if args.peer and (not args.serve or args.reference_at or args.transport != "rest"):
        raise SystemExit("error: --peer needs --serve and --transport rest, without --reference-at")
    if args.reference_at and not args.serve:
        raise SystemExit("error: --reference-at needs --serve (the reference is the model the started server runs)")
    from perf.bench import heavy_processes, host_speed_probe_ms

    heavy_at_start, load_at_start = heavy_processes(), [round(x, 2) for x in os.getloadavg()]
    args.host_speed_at_start = host_speed_probe_ms()
    server = None
    url, target = args.url, args.grpc
    if args.peer:
        from perf.peer import run_rounds

        started = datetime.now(timezone.utc)
        rows = run_rounds(args, payloads, shlex.split(args.serve_args), run_transport)
        return _write(args, rows, started, heavy_at_start, load_at_start, payloads, None, None, {})
    if args.serve:
        server = LocalServer(shlex.split(args.serve_args))
        server.wait_ready()
        url, target = server.url, f"127.0.0.1:{server.grpc_port}"
    metrics_url = args.metrics_url or url
    transports = ["rest", "grpc"] if args.transport == "both" else [args.transport]
    started = datetime.now(timezone.utc)
    rows: list[dict] = []
    model_info: dict = {}
    try:
        if url:
            try:
                headers = {"X-API-Key": args.api_key} if args.api_key else {}
                model_info = httpx.get(url.rstrip("/") + "/v1/model", headers=headers, timeout=10).json()
            except (httpx.HTTPError, ValueError):
                model_info = {}
        reference = None
        if args.reference_at:
            from perf.reference import ServedReference

            reference = ServedReference(shlex.split(args.serve_args), payloads[0])
        plan = [(r, g) for r in range(args.rounds) for g in ("off", "on")] if args.alternate_geometry else [(0, None)]
        for round_index, geometry in plan:
            if geometry is not None:
                args.geometry = geometry
            for transport in transports:
                levels = asyncio.run(run_transport(transport, url, target, metrics_url, args, payloads, reference))
                for row in levels:
                    row.update(round=round_index, geometry=args.geometry)
                rows += levels
    finally:
        if server is not None:
            server.stop()
    return _write(args, rows, started, heavy_at_start, load_at_start, payloads, url, target, model_info)


def _write(args, rows, started, heavy_at_start, load_at_start, payloads, url, target, model_info) -> int:
    from perf.bench import heavy_processes, host_speed_probe_ms

    document = {
        "meta": {
            "command": portable("aden " + " ".join(sys.argv[1:])),
            "date": started.isoformat(timespec="seconds"),
            "client_hardware": describe_hardware(),
            "load_average_at_start": load_at_start,
            "load_average_at_end": [round(x, 2) for x in os.getloadavg()],
            "other_heavy_processes_at_start": heavy_at_start,
            "other_heavy_processes_at_end": heavy_processes(),
            # ms of perf/bench.py's fixed Python loop, at the start and the end: the shared host's speed then
            "host_speed_probe_ms": [getattr(args, "host_speed_at_start", None), host_speed_probe_ms()],
            "url": url,
            "grpc": target,
            "served_here": bool(args.serve),
            "serve_args": args.serve_args,
            "reference_at": args.reference_at,
            "views": args.views,
            "image_bytes": [len(b) for b in payloads[0]],
            "size": None if args.images else args.size,
            "images": [str(path) for path in args.images] if args.images else None,
            "photos": None if args.images else args.photos,
            "requests_per_level": args.requests,
            "seconds_per_level": args.duration,
            "warmup": args.warmup,
            "arrivals": args.arrivals,
            "peer": args.peer,
            "alternate_geometry": args.alternate_geometry,
            "rounds": args.rounds if args.peer or args.alternate_geometry else None,
            "model": model_info,
        },
        "levels": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(document, indent=2) + "\n")
    with args.out.with_suffix(".csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS)
        writer.writeheader()
        writer.writerows(csv_rows(rows))
    print(f"wrote {args.out} and {args.out.with_suffix('.csv')}")
    return 0

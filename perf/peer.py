"""`aden loadtest --serve --peer litserve --rounds 3`: `aden serve` against the same predictor served by LitServe.

Round by round: the bare model call is timed in a fresh process (its main thread, nothing else running), then
`aden serve` is started on loopback, driven through the levels and stopped, then LitServe (perf/litserve_peer.py)
the same way. Alternating hits both servers alike with the machine's drift; docs/performance.md reports the
medians over rounds and their ratios (perf/report.py). Both get the same payloads over REST; LitServe has no
/metrics and no gRPC, so only the client's figures and the answers' own timing are compared.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence

from perf.local_servers import LocalServer, PeerServer

PEERS = ("litserve",)


def bare_call(views: int, size: str, seed: int, repeats: int = 20) -> dict:
    """One set of `views` of the load test's photos, decoded as the service does, then the model call timed on
    the main thread of this process: what a served call should cost (service/model_thread.py)."""
    import torch

    from perf.photos import jpeg_views
    from service.decoding import prepare_image
    from service.server import load_model
    from service.settings import ServiceSettings

    settings = ServiceSettings()
    torch.set_num_threads(settings.resolved_threads())
    predictor, info = load_model(settings)
    width, height = (int(v) for v in size.lower().split("x"))
    jpegs = jpeg_views(views, width, height, seed=seed)  # the load test's payload (perf/loadtest.py)
    size, max_pixels = info.image_size, settings.max_image_pixels
    prepared = [prepare_image(data, None, size, max_pixels, i) for i, data in enumerate(jpegs)]
    one_set = (torch.stack([c for c, *_ in prepared]), torch.stack([p for _, p, _ in prepared]))
    times = []
    for _ in range(repeats + 3):
        started = time.perf_counter()
        predictor.predict_prepared([one_set], settings.default_top_k)
        times.append(time.perf_counter() - started)
    return {"views": views, "median_ms": 1000 * statistics.median(times[3:]), "samples": repeats}


def measure_bare_call(views: int, size: str, seed: int) -> dict:
    """`bare_call` in a fresh process."""
    command = [sys.executable, "-m", "perf.peer", "--bare-call", str(views), "--size", size, "--seed", str(seed)]
    out = subprocess.run(command, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_rounds(
    args: argparse.Namespace, payloads: Sequence[Sequence[bytes]], serve_flags: Sequence[str], drive
) -> list:
    """`drive(transport, url, grpc_target, metrics_url, args, payloads)`: the load test's levels against one server
    (perf/loadtest.py: run_transport), passed in so that this module does not import the load test."""
    rows: list[dict] = []
    for round_index in range(args.rounds):
        bare = measure_bare_call(len(payloads[0]), args.size, args.seed) if not args.images else None
        for name in ("aden", args.peer):
            server = LocalServer(serve_flags) if name == "aden" else PeerServer(name)
            try:
                server.wait_ready()
                metrics_url = server.url if name == "aden" else None
                levels = asyncio.run(drive("rest", server.url, None, metrics_url, args, payloads))
            finally:
                server.stop()
            for row in levels:
                row.update(server_name=name, round=round_index)
                if name == "aden":
                    row["bare_call"] = bare
            rows += levels
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="the bare model call, timed in this process (JSON on stdout)")
    parser.add_argument("--bare-call", type=int, required=True, metavar="VIEWS")
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    print(json.dumps(bare_call(args.bare_call, args.size, args.seed)))


if __name__ == "__main__":
    main()

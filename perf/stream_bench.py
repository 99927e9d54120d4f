"""The per-frame update of a capture session (issue 30): gRPC StreamPoses on one `aden serve` on loopback, over the
dense walk-arounds of `aden evaluate-capture`'s split, each frame sent once the last one is answered (as a live
capture sends them), geometry on, the render's intrinsics given.

Per frame the server's own timing (the answer's timing: from the frame's arrival to its answer; its decode and SIFT;
the model's call for [frame 0, frame]) and the client's wall time from sending it to its answer. The matching of
the frame with its neighbours and keyframes and the rotation averaging run beside the model's call, so their share
is what the total has beyond the decode and the model. Writes one JSON (--out) for `aden perf-report --stream`.

    python -m perf.stream_bench ~/.cache/aden-learn/walk-dense --sequences 4 --out docs/performance/stream.json
"""

from __future__ import annotations

import argparse
import json
import queue
import statistics
import sys
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

from model.hardware import describe_hardware
from model.portable_paths import portable
from perf.bench import host_speed_probe_ms
from perf.local_servers import LocalServer


def walk_arounds(root: Path, count: int) -> list[tuple[str, list[Path], tuple[float, float, float, float]]]:
    """The first `count` test sequences of a dense render: (name, frame paths in order, intrinsics)."""
    from model.data.co3d import CO3DDataset
    from model.data.co3d_format import list_categories

    out = []
    for category in list_categories(root):
        dataset = CO3DDataset(root, [category], "test", 224, 2, jitter=False, fixed_orders=True)
        for s, entry in enumerate(dataset.sequences):
            whole = dataset.get_set(s, [0])
            k = whole["intrinsics"][0].double().numpy()
            paths = [root / p for p in dataset.get_set(s, list(range(len(entry.frames))))["image_paths"]]
            out.append((entry.name, paths, (float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))))
            if len(out) == count:
                return out
    return out


def paced(paths: list[Path], answered: queue.Queue, sent: list[float]) -> Iterator[tuple[str, bytes]]:
    """The frames one at a time: the next is read and sent only once the last one is answered."""
    for n, path in enumerate(paths):
        if n:
            answered.get()
        sent.append(time.perf_counter())
        yield path.name, path.read_bytes()


def stream_one(target: str, paths: list[Path], intrinsics) -> list[dict]:
    from service.client.grpc_transport import GrpcClient

    answered: queue.Queue = queue.Queue()
    sent: list[float] = []
    rows = []
    with GrpcClient(target, timeout_s=120) as client:
        for update in client.stream(paced(paths, answered, sent), top_k=3, geometry=True, intrinsics=intrinsics):
            wall = time.perf_counter() - sent[update.frame_index]
            t = update.estimate.timing
            rows.append(
                {
                    "frame": update.frame_index,
                    "status": update.status,
                    "total_ms": 1000 * t.total_s,
                    "decode_and_features_ms": 1000 * t.preprocess_s,
                    "model_ms": 1000 * t.inference_s,
                    "client_ms": 1000 * wall,
                }
            )
            answered.put(None)
    return rows


def summary(rows: list[dict]) -> dict:
    later = [r for r in rows if r["frame"] > 0]  # frame 0 has no model call and no pair
    keys = ("total_ms", "decode_and_features_ms", "model_ms", "client_ms")
    out = {key: {"p50": statistics.median(r[key] for r in later)} for key in keys}
    for key in keys:
        values = sorted(r[key] for r in later)
        out[key]["p90"] = values[min(len(values) - 1, int(0.9 * len(values)))]
    out["frames"] = len(later)
    out["statuses"] = {s: sum(r["status"] == s for r in rows) for s in sorted({r["status"] for r in rows})}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path, help="a dense render (model/multiview/capture_eval.py's docstring)")
    parser.add_argument("--sequences", type=int, default=4)
    parser.add_argument("--checkpoint", default=None, help="aden serve --checkpoint (default: the shipped model)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    walks = walk_arounds(args.data, args.sequences)
    extra = ["--checkpoint", args.checkpoint] if args.checkpoint else []
    probe_start = host_speed_probe_ms()
    server = LocalServer(extra)
    try:
        server.wait_ready()
        target = f"127.0.0.1:{server.grpc_port}"
        stream_one(target, walks[0][1][:3], walks[0][2])  # warm-up: the first session's imports and allocations
        sequences = []
        for name, paths, intrinsics in walks:
            rows = stream_one(target, paths, intrinsics)
            sequences.append({"sequence": name, "frames": rows, "summary": summary(rows)})
            print(f"{name}: {json.dumps(sequences[-1]['summary'])}", flush=True)
    finally:
        server.stop()
    document = {
        "meta": {
            "command": portable("python -m perf.stream_bench " + " ".join(sys.argv[1:] if argv is None else argv)),
            "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "hardware": describe_hardware(),
            "host_speed_probe_ms": [round(probe_start, 1), round(host_speed_probe_ms(), 1)],
            "data": str(args.data),
        },
        "summary": summary([r for s in sequences for r in s["frames"]]),
        "sequences": sequences,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(document, indent=1))
    print(json.dumps(document["summary"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""docs/performance.md's section on a capture session's per-frame update (issue 30), from perf/stream_bench.py's
JSON."""

from __future__ import annotations

GOAL_UPDATE_MS = 300.0  # the median per-frame update of a dense walk-around, 2 cores

STAGES = (
    ("total_ms", "the frame's update in the server (arrival to answer)"),
    ("decode_and_features_ms", "decode + SIFT"),
    ("model_ms", "the model's call for [frame 0, frame] (in the batcher, beside the matching)"),
    ("client_ms", "the client's wall time, send to answer (loopback gRPC)"),
)


def section(documents, table, fmt) -> list[str]:
    if not documents:
        return []
    out = [
        "## A capture session's frame: gRPC StreamPoses (issue 30)",
        "",
        "One `aden serve` on loopback; dense walk-arounds (36 frames of 320x240 about 10 degrees apart, held-out "
        "objects in a papered room: `aden evaluate-capture`'s split), each frame sent once the last is answered, "
        "geometry on, the render's intrinsics given. The matching of a frame with its neighbours and keyframes, "
        "the rotation averaging and the answers of the frames that moved run in the decode threads beside the "
        "model's call: their share is what the total has beyond decode and model. Frames after the first; "
        "medians and p90 over every frame of the sequences.",
        "",
    ]
    rows, goals = [], []
    for document in documents:
        m, s = document["meta"], document["summary"]
        probe = m.get("host_speed_probe_ms")
        speed = f"; host speed probe {probe[0]} / {probe[1]} ms at start / end" if probe else ""
        out.append(f"- `{m['command']}`, {m['date']} (hardware: {m['hardware']}{speed}).")
        for key, name in STAGES:
            rows.append([name, s[key]["p50"], s[key]["p90"]])
        goals.append((s["total_ms"]["p50"], s["frames"], len(document["sequences"])))
    out.append("")
    out += table(
        ["goal", "measured", "bound", "verdict"],
        [
            [f"median per-frame update ({frames} frames of {count} walk-arounds)", f"{fmt(p50)} ms",
             f"<= {fmt(GOAL_UPDATE_MS)} ms", "**met**" if p50 <= GOAL_UPDATE_MS else "**not met**"]
            for p50, frames, count in goals
        ],
    )  # fmt: skip
    out += table(["stage", "p50 (ms)", "p90 (ms)"], rows)
    return out

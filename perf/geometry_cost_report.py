"""docs/performance.md's section on issue 18's speed goal: what `geometry=on` adds to the REST latency.

From `aden loadtest --serve --alternate-geometry --rounds R` JSON: one server, each round the levels with geometry
off then on; per level, the median over rounds of each round's p50 latency, and their difference.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from pathlib import Path

GOAL_EXTRA_MS = 250.0  # geometry=on adds at most this to the median REST latency (9 photos of 640x480, c=1)
GOAL_VIEWS = 9


def _p50s(rows: Sequence[dict], geometry: str, concurrency: int) -> list[float]:
    return [r["latency_ms"]["p50"] for r in rows if r.get("geometry") == geometry and r["concurrency"] == concurrency]


def section(documents: Sequence[dict], table, fmt) -> list[str]:
    if not documents:
        return []
    out = [
        "## Geometry's cost: `geometry=on` against off, same server (issue 18)",
        "",
        "One `aden serve`, each round the level with geometry off then on (SIFT on each photo at most "
        "model/two_view/settings.py's SESSION_FEATURE_MAX_SIDE pixels and SESSION_MAX_FEATURES features in the "
        "decode threads, then every pair of the set matched, poselib's LO-RANSAC relative poses, the rotations "
        "averaged over the trusted pairs and each photo ranked against its evidence: model/multiview); the figure "
        "is the median over rounds of each round's p50 latency. Two kinds of photos: different photographs "
        "(perf/photos.py), whose pairs find few matches, so the cost of the features, the matching and the "
        "relative-pose fits alone; and scikit-image's motorcycle stereo pair, left and right in turn "
        "(perf/photos.py stereo_views), whose pairs are trusted, so the cost also holds the averaging and the "
        "scoring of every hypothesis against the evidence. The host speed probe is perf/bench.py's fixed Python "
        "loop (lower is faster): a shared host's speed can change within an hour with nothing showing in its "
        "load, and a slow host inflates geometry's cost with it.",
        "",
    ]
    rows_out, goals = [], []
    for document in documents:
        m = document["meta"]
        photos = photos_of(m)
        bounds = (m.get("model") or {}).get("geometry", {})
        served = (
            f"; features at {bounds['feature_max_side']} px, at most {bounds['max_features']}"
            if "feature_max_side" in bounds
            else ""
        )
        probe = m.get("host_speed_probe_ms")
        speed = f"; host speed probe {probe[0]} / {probe[1]} ms at start / end" if probe else ""
        out.append(f"- {photos}: `{m['command']}`, {m['date']} (hardware: {m['client_hardware']}{served}{speed}).")
        views = int(m["views"])
        rows = [r for r in document["levels"] if r["mode"] == "closed"]
        for concurrency in sorted({r["concurrency"] for r in rows}):
            off, on = _p50s(rows, "off", concurrency), _p50s(rows, "on", concurrency)
            extra = statistics.median(on) - statistics.median(off) if off and on else math.nan
            rows_out.append(
                [photos, views, concurrency, " / ".join(fmt(v) for v in off), " / ".join(fmt(v) for v in on), extra]
            )
            if (views, concurrency) == (GOAL_VIEWS, 1):
                goals.append((photos, statistics.median(off), statistics.median(on), extra))
    out.append("")
    if goals:
        out += table(
            ["goal", "photos", "measured", "bound", "verdict"],
            [[f"REST c=1, {GOAL_VIEWS} photos of 640x480: median latency with geometry on minus off", photos,
              f"{fmt(on)} - {fmt(off)} = {fmt(extra)} ms", f"<= {fmt(GOAL_EXTRA_MS)} ms",
              "**met**" if extra <= GOAL_EXTRA_MS else "**not met**"] for photos, off, on, extra in goals],
        )  # fmt: skip
    out += table(
        ["photos", "images", "concurrency", "p50 off (rounds, ms)", "p50 on (rounds, ms)", "on - off (ms)"], rows_out
    )
    breakdown = breakdown_rows(documents)
    if breakdown:
        out += [
            "",
            "Where a request's time goes, from the server's /metrics over each level (means per request, the model "
            "call per batch; medians over rounds). The features of each photo start in the decode threads as it "
            "is decoded; the matching and fitting of every pair follow; the model's call, with the scoring "
            "against the evidence, comes after.",
            "",
        ]
        out += table(
            ["photos", "geometry", "request (ms)", "decode (ms)", "features + pairs (ms)", "model call (ms)"],
            breakdown,
        )
    return out


def breakdown_rows(documents: Sequence[dict]) -> list[list]:
    """Per run and geometry setting at c=1: the medians over rounds of the server's stage means."""
    rows = []
    for document in documents:
        levels = [r for r in document["levels"] if r["mode"] == "closed" and r["concurrency"] == 1]
        if not any("geometry" in r.get("server", {}) for r in levels):
            continue  # a run from before the server split had the geometry stage
        for geometry in ("off", "on"):
            servers = [r["server"] for r in levels if r.get("geometry") == geometry]
            if servers:
                stages = ("request", "preprocess", "geometry", "inference_per_batch")
                rows.append([photos_of(document["meta"]), geometry, *(_median_mean_ms(servers, s) for s in stages)])
    return rows


def _median_mean_ms(servers: Sequence[dict], stage: str) -> float:
    values = [v for v in (s.get(stage, {}).get("mean_ms", math.nan) for s in servers) if not math.isnan(v)]
    return statistics.median(values) if values else math.nan


def photos_of(meta: dict) -> str:
    """What a load test sent: its generated photos (a size), or the folder of the files it was given."""
    if meta.get("size"):
        kind = "the stereo pair in turn" if meta.get("photos") == "stereo" else "different photographs"
        return f"{kind}, {meta['size']}"
    folders = sorted({str(Path(path).parent) for path in meta.get("images") or []})
    return "the photos in " + ", ".join(f"`{folder}`" for folder in folders) if folders else "the given photos"

"""docs/performance.md's section on issue 18's speed goal: what `geometry=on` adds to the REST latency.

From `aden loadtest --serve --alternate-geometry --rounds R` JSON: one server, each round the levels with geometry
off then on; per level, the median over rounds of each round's p50 latency, and their difference.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence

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
        "One `aden serve`, each round the level with geometry off then on (SIFT at most "
        "service/geometry.py's MAX_SIDE pixels and MAX_FEATURES features, matching and MAGSAC in the decode "
        "threads); the figure is the median over rounds of each round's p50 latency. The load test's photos are "
        "different photographs (perf/photos.py), so their pairs find few matches: this is the cost of the features, "
        "the matching and the essential-matrix fits, without the guidance and refinement a trusted pair adds.",
        "",
    ]
    rows_out, goal = [], None
    for document in documents:
        m = document["meta"]
        out.append(f"- `{m['command']}`, {m['date']} (hardware: {m['client_hardware']}).")
        views = int(m["views"])
        rows = [r for r in document["levels"] if r["mode"] == "closed"]
        for concurrency in sorted({r["concurrency"] for r in rows}):
            off, on = _p50s(rows, "off", concurrency), _p50s(rows, "on", concurrency)
            extra = statistics.median(on) - statistics.median(off) if off and on else math.nan
            rows_out.append(
                [views, concurrency, " / ".join(fmt(v) for v in off), " / ".join(fmt(v) for v in on), extra]
            )
            if (views, concurrency) == (GOAL_VIEWS, 1):
                goal = (statistics.median(off), statistics.median(on), extra)
    out.append("")
    if goal is not None:
        ok = goal[2] <= GOAL_EXTRA_MS
        out += table(
            ["goal", "measured", "bound", "verdict"],
            [[f"REST c=1, {GOAL_VIEWS} photos of 640x480: median latency with geometry on minus off",
              f"{fmt(goal[1])} - {fmt(goal[0])} = {fmt(goal[2])} ms", f"<= {fmt(GOAL_EXTRA_MS)} ms",
              "**met**" if ok else "**not met**"]],
        )  # fmt: skip
    out += table(["images", "concurrency", "p50 off (rounds, ms)", "p50 on (rounds, ms)", "on - off (ms)"], rows_out)
    return out

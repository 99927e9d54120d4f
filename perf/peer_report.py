"""docs/performance.md's section on issue 20: `aden serve` against LitServe, and the served call against a bare one.

From `aden loadtest --peer litserve --rounds R` JSON (perf/peer.py): per server and level, the median over rounds of
each round's figure (p50 latency at c=1, images/s at c=16), and their ratio; the goals are judged from those.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence

GOAL_LATENCY_RATIO = 0.9  # c=1 median latency, aden serve / LitServe, at most
GOAL_THROUGHPUT_RATIO = 1.1  # c=16 images/s, aden serve / LitServe, at least
GOAL_LATENCY_VIEWS = (3, 9)
GOAL_THROUGHPUT = (9, 16)  # views, concurrency


def _views(document: dict) -> int:
    return int(document["meta"]["views"])


def _median_over_rounds(rows: Sequence[dict], server: str, concurrency: int, figure) -> tuple[float, list[float]]:
    values = [figure(r) for r in rows if r["server_name"] == server and r.get("concurrency") == concurrency]
    return (statistics.median(values) if values else float("nan")), values


def _p50(row: dict) -> float:
    return row["latency_ms"]["p50"]


def _images_per_s(row: dict) -> float:
    return row["images_per_s"]


def comparisons(document: dict) -> list[dict]:
    """One entry per concurrency level of the file: both servers' medians over rounds, their ratio."""
    rows = document["levels"]
    peer = document["meta"]["peer"]
    out = []
    for concurrency in sorted({r["concurrency"] for r in rows}):
        figure, name = (_p50, "median latency (ms)") if concurrency == 1 else (_images_per_s, "images/s")
        ours, our_rounds = _median_over_rounds(rows, "aden", concurrency, figure)
        theirs, their_rounds = _median_over_rounds(rows, peer, concurrency, figure)
        out.append(
            {
                "views": _views(document),
                "concurrency": concurrency,
                "figure": name,
                "aden": ours,
                "peer": theirs,
                "ratio": ours / theirs,
                "aden_rounds": our_rounds,
                "peer_rounds": their_rounds,
                "serve_args": document["meta"]["serve_args"],
                "errors": sum(sum(r["errors"].values()) for r in rows if r.get("concurrency") == concurrency),
            }
        )
    return out


def served_vs_bare(document: dict) -> dict | None:
    """The model call inside `aden serve` at c=1 (the answers' own inference time) against the bare call."""
    rows = [r for r in document["levels"] if r["server_name"] == "aden" and r.get("concurrency") == 1]
    bare = [r["bare_call"]["median_ms"] for r in rows if r.get("bare_call")]
    if not rows or not bare:
        return None
    served = statistics.median(r["answer_timing_ms"]["inference"] for r in rows)
    return {"views": _views(document), "served": served, "bare": statistics.median(bare), "rounds": len(rows)}


def _goal(entries: Sequence[dict], views: int, concurrency: int, serve_args: str = "") -> dict | None:
    for entry in entries:
        if (entry["views"], entry["concurrency"], entry["serve_args"]) == (views, concurrency, serve_args):
            return entry
    return None


def _verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("**met**" if ok else "**not met**")


def section(documents: Sequence[dict], table, fmt) -> list[str]:
    if not documents:
        return []
    entries = [entry for document in documents for entry in comparisons(document)]
    peer = documents[0]["meta"]["peer"]
    rounds = documents[0]["meta"]["rounds"]
    out = [
        "## Against LitServe: the same predictor served by LitServe 0.2.19 (issue 20)",
        "",
        f"`aden serve` and {peer} (perf/litserve_peer.py: its uvicorn with uvloop and httptools, one inference "
        "worker process, 5 ms batching window, at most 3 sets a batch) serve the same checkpoint with the project's "
        "decoding and answer schema; both are driven by `aden loadtest` over REST with the same 640x480 JPEGs, "
        f"one server at a time, alternated {rounds} times. Each figure is the median over rounds of the round's "
        "figure (p50 latency at c=1, images/s at c=16).",
        "",
    ]
    for document in documents:
        m = document["meta"]
        out.append(f"- `{m['command']}`, {m['date']} (hardware: {m['client_hardware']}; {_machine_state(m)}).")
    out.append("")
    goal_rows = []
    for views in GOAL_LATENCY_VIEWS:
        entry = _goal(entries, views, 1)
        ok = None if entry is None else entry["ratio"] <= GOAL_LATENCY_RATIO
        goal_rows.append(
            [f"c=1, {views} images: median latency, aden / {peer}", _ratio_text(entry, fmt, "ms"),
             f"<= {GOAL_LATENCY_RATIO}x", _verdict(ok)]
        )  # fmt: skip
    views, concurrency = GOAL_THROUGHPUT
    entry = _goal(entries, views, concurrency)
    ok = None if entry is None else entry["ratio"] >= GOAL_THROUGHPUT_RATIO
    goal_rows.append(
        [f"c={concurrency}, {views} images: images/s, aden / {peer}", _ratio_text(entry, fmt, "img/s"),
         f">= {GOAL_THROUGHPUT_RATIO}x", _verdict(ok)]
    )  # fmt: skip
    out += table(["goal", "measured (aden / peer)", "bound", "verdict"], goal_rows)
    out += ["### Every level, every round", ""]
    out += table(
        ["images", "concurrency", "aden serve flags", "figure", "aden (rounds)", f"{peer} (rounds)", "ratio",
         "errors"],
        [[e["views"], e["concurrency"], f"`{e['serve_args']}`" if e["serve_args"] else "defaults", e["figure"],
          " / ".join(fmt(v) for v in e["aden_rounds"]), " / ".join(fmt(v) for v in e["peer_rounds"]),
          f"{e['ratio']:.2f}x", e["errors"]] for e in entries],
    )  # fmt: skip
    bare_rows = [row for row in (served_vs_bare(d) for d in documents if not d["meta"]["serve_args"]) if row]
    if bare_rows:
        out += [
            "### The model call inside the server against a bare one",
            "",
            "Served: the answers' own inference time at c=1 (median over the rounds' medians). Bare: the same "
            "set's model call timed on the main thread of a fresh process, nothing else running, each round "
            "just before the servers (perf/peer.py). The model is loaded, warmed up and run on one thread "
            "(service/model_thread.py), so the process holds one OpenMP team.",
            "",
        ]
        out += table(
            ["images", "served call (ms)", "bare call (ms)", "served / bare"],
            [[r["views"], r["served"], r["bare"], f"{r['served'] / r['bare']:.2f}x"] for r in sorted(
                bare_rows, key=lambda r: r["views"])],
        )  # fmt: skip
    return out


def _machine_state(meta: dict, cores: int = 2) -> str:
    """The rule of perf/report.py: the run keeps about `cores` busy, so a 1-minute load above cores + 0.75 at its
    end, or another heavy process seen, means something else ran too."""
    end = meta.get("load_average_at_end") or [math.inf]
    others = meta.get("other_heavy_processes_at_start", []) + meta.get("other_heavy_processes_at_end", [])
    if others or end[0] >= cores + 0.75:
        return f"LOADED (1-minute load at the end {end[0]}, others {sorted(set(others))}): not representative"
    return f"quiet (1-minute load at the end {end[0]})"


def _ratio_text(entry: dict | None, fmt, unit: str) -> str:
    if entry is None:
        return "-"
    return f"{fmt(entry['aden'])} / {fmt(entry['peer'])} {unit} = {entry['ratio']:.3f}x"

"""docs/performance.md's section on the ONNX Runtime options tried against the served session (perf/ort_options.py)."""

from __future__ import annotations


def section(bench: dict, table, fmt) -> list[str]:
    rows = bench.get("ort_options") or []
    if not rows:
        return []
    meta, first = bench["meta"], rows[0]
    out = [
        "## ONNX Runtime options against the served session (issue 32)",
        "",
        f"`{meta['command']}`, {meta['date']} ({meta['hardware']}). The served graph for {first['n']} real photos "
        f"(640x480, the service's crops), {first['threads']} intra-op threads, each session differing from the "
        "served one in one thing, all timed round-robin in one run (perf/ort_options.py). Fidelity is against the "
        "served session's outputs on the same photos: the largest change of any hypothesis' rotation and of any "
        "logit, and on how many of images 2..N the top-1 hypothesis stays the same. An option is adoptable only "
        "if it is faster and leaves the answers as they are.",
        "",
    ]
    out += table(
        ["session", "median ms", "p90 ms", "served / this", "max rotation change (deg)", "max logit change",
         "top-1 unchanged"],
        [
            [
                r["name"],
                r["median_ms"],
                r["p90_ms"],
                f"{r['speedup']:.2f}x",
                fmt(r["max_rotation_change_deg"], 3),
                fmt(r["max_logit_change"], 3),
                f"{r['top1_same']} of {r['images']}",
            ]
            for r in rows
        ],
    )  # fmt: skip
    return out

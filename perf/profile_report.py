"""docs/performance.md's section on where the served forward's time goes (issue 32), from `aden bench`'s profile.

Each stage against the limit this host sets: its FLOPs at the fp32 matmul roofline of the same run (the floor),
and the share of that roofline it reaches. The ranking's floor is its FLOPs alone; its time is Python and small
tensor ops, bound by neither.
"""

from __future__ import annotations


def section(bench: dict, table, fmt) -> list[str]:
    rows = bench.get("profile") or []
    roofline = (bench.get("roofline") or {}).get("fp32", {}).get("gflops_median")
    if not rows or not roofline:
        return []
    meta = bench["meta"]
    first = rows[0]
    out = [
        "## Where the time goes: the served forward stage by stage, against the fp32 roofline (issue 32)",
        "",
        f"`{meta['command']}`, {meta['date']} ({meta['hardware']}). One set of {first['n']} images, "
        f"M = {first['m']}, the torch path of the served checkpoint (BatchNorms folded), each stage timed alone on "
        "the previous stage's output; the whole call is forward and ranking in one call, as the server makes it. "
        "FLOPs count matmuls and convolutions (2 per multiply-add). Floor: those FLOPs at this run's median fp32 "
        f"matmul roofline, {fmt(roofline)} GFLOP/s, the best time the hardware allows a stage.",
        "",
    ]
    out += table(
        ["stage", "median ms", "p90 ms", "GFLOP", "GFLOP/s", "of the roofline", "floor ms"],
        [
            [
                r["stage"],
                r["median_ms"],
                r["p90_ms"],
                fmt(r["gflop"], 3),
                r["gflops_per_s"],
                f"{r['of_fp32_roofline']:.0%}",
                r["floor_ms"],
            ]
            for r in rows
        ],
    )
    return out

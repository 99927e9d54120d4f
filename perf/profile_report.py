"""docs/performance.md's section on where the served forward's time goes (issue 32), from `aden bench`'s profile.

Each stage against the limit this host sets: its FLOPs at the fp32 matmul roofline of the same run (the floor),
and the share of that roofline it reaches. The ranking's floor is its FLOPs alone; its time is Python and small
tensor ops, bound by neither.
"""

from __future__ import annotations


def section(bench: dict, table, fmt) -> list[str]:
    rows = bench.get("profile") or []
    roofline = (bench.get("roofline") or {}).get("fp32", {}).get("gflops_best")  # what perf/bench.py divides by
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
        "FLOPs count matmuls and convolutions (2 per multiply-add). Floor: those FLOPs at this run's best fp32 "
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


def ort_section(bench: dict, table, fmt) -> list[str]:
    """The served ONNX graph's stages by ORT's profiler (perf/ort_profile.py), against the same roofline."""
    profile = bench.get("ort_profile")
    roofline = (bench.get("roofline") or {}).get("fp32", {}).get("gflops_best")
    if not profile or not roofline:
        return []
    meta, rows = bench["meta"], profile["rows"]
    first = rows[0]
    floor = sum(r.get("floor_ms") or 0.0 for r in rows)
    out = [
        "## The served ONNX graph stage by stage (issue 32)",
        "",
        f"`{meta['command']}`, {meta['date']} ({meta['hardware']}). What the service runs on this CPU: the exported "
        f"graph for {first['n']} real photos in the served session ({first['threads']} intra-op threads), ONNX "
        f"Runtime's profiler on, medians over {profile['runs']} runs (perf/ort_profile.py). A kernel's stage is the "
        "module its node was exported from (nodes ORT fused count with the kernel run before them); conv / matmul "
        "/ other split each stage by what bounds it: arithmetic (convolutions, MatMul and Gemm) or memory "
        "(element-wise ops, norms, reshapes). GFLOP are the torch profile's above; the floor is the same roofline's.",
        "",
    ]
    out += table(
        ["stage", "median ms", "conv ms", "matmul ms", "other ms", "GFLOP", "GFLOP/s", "of the roofline",
         "floor ms"],
        [
            [r["stage"], r["median_ms"], r["conv"], r["matmul"], r["other"],
             fmt(r["gflop"], 3) if r.get("gflop") else "-", r.get("gflops_per_s", "-"),
             f"{r['of_fp32_roofline']:.0%}" if "of_fp32_roofline" in r else "-", r.get("floor_ms", "-")]
            for r in rows
        ],
    )  # fmt: skip
    other = sum(r["other"] for r in rows)
    out += [
        f"A run: {fmt(profile['run_ms'])} ms, of which kernels {fmt(profile['kernels_ms'])} ms; memory-bound "
        f"kernels (other) {fmt(other)} ms. The FLOPs' floor at the roofline is {fmt(floor)} ms, so the graph runs "
        f"at {floor / profile['run_ms']:.0%} of what this host's matmul speed allows.",
        "",
    ]
    return out

"""`aden perf-report`: docs/performance.md from the JSON of `aden bench`, `aden loadtest` and `aden evaluate`.

Every figure comes from those files; each goal of issue 6 is judged here, from the numbers, as met or not.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from collections.abc import Sequence
from pathlib import Path

from model.evaluation.comparison import BOX_LABELS, BOX_NOTES, shared_box_mode
from perf import geometry_cost_report, ort_options_report, peer_report, profile_report, stream_report

# The forward's bound: issue 6's 50 ms was set with bf16 on a CPU that has it natively; issue 32's 60 ms holds
# where the forward runs in fp32 (no AMX or AVX512-BF16).
GOAL_FORWARD_MS = {"bf16": 50.0, "fp32": 60.0}
GOAL_E2E_RATIO = 1.25
GOAL_THROUGHPUT_SHARE = 0.85
GOAL_DECODE_MS = 25.0
GOAL_ACC_POINTS = 0.5
GOAL_CONCURRENCY = 16


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bench", type=Path, required=True, help="`aden bench` JSON")
    parser.add_argument(
        "--bench-repeats", type=Path, nargs="*", default=[], help="other runs of the same bench (the goal row's median)"
    )
    parser.add_argument("--loadtest", type=Path, nargs="*", default=[], help="`aden loadtest` JSON files")
    parser.add_argument("--eval", type=Path, nargs="*", default=[], help="`aden evaluate` JSON of fp32, bf16, ...")
    parser.add_argument("--peer", type=Path, nargs="*", default=[], help="`aden loadtest --peer` JSON (issue 20)")
    parser.add_argument(
        "--geometry-cost", type=Path, nargs="*", default=[], help="`aden loadtest --alternate-geometry` JSON (issue 18)"
    )
    parser.add_argument(
        "--stream", type=Path, nargs="*", default=[], help="perf/stream_bench.py JSON (issue 30's capture session)"
    )
    parser.add_argument("--out", type=Path, default=Path("docs/performance.md"))


def fmt(value, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:,.{digits}f}"
    return str(value)


def table(header: Sequence[str], rows: Sequence[Sequence]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) if not isinstance(v, str) else v for v in row) + " |" for row in rows]
    return lines + [""]


def verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("**met**" if ok else "**not met**")


def images_per_s_at(throughput: Sequence[dict], images: float) -> float:
    """The raw model's images/s at `images` per call, linear between the measured batch sizes (clamped)."""
    points = sorted((row["images"], row["images_per_s"]) for row in throughput)
    if not points:
        return math.nan
    if images <= points[0][0]:
        return points[0][1]
    for (x0, y0), (x1, y1) in zip(points, points[1:], strict=False):
        if images <= x1:
            return y0 + (y1 - y0) * (images - x0) / (x1 - x0)
    return points[-1][1]


def forward_at(bench: dict, preset: str, n: int, m: int, precision: str) -> dict | None:
    for row in bench.get("forward", []):
        if (row["preset"], row["n"], row["m"], row["precision"]) == (preset, n, m, precision):
            return row
    return None


def alternatives_notes(bench: dict) -> list[str]:
    """One line each on torch.compile and ONNX Runtime against the adopted path, from the fast-path table."""
    rows = {r["name"]: r for r in bench.get("fast_path", [])}
    adopted = next((r for name, r in rows.items() if name.endswith("adopted)")), None)
    native = bench["meta"].get("bf16_native", True)
    notes = []
    for name, r in rows.items():
        if adopted is None or "median_ms" not in adopted:
            break
        if "torch.compile" in name and "median_ms" in r:
            notes.append(
                f"- torch.compile is opt-in (`aden serve --compile`, ADEN_COMPILE=true): {fmt(r['median_ms'])} ms "
                f"against {fmt(adopted['median_ms'])} ms for 9 images, for {fmt(r['first_call_s'])} s of compiling "
                "before the server reports ready; off by default, so a server (and each test server) starts in seconds."
            )
        elif name.startswith("ONNX Runtime"):
            figure = f"{fmt(r['median_ms'])} ms" if "median_ms" in r else f"not measured ({r.get('error', '-')})"
            role = (
                "opt-in here (`aden serve --runtime onnxruntime`): the adopted path's bf16 is native on this CPU"
                if native
                else "the service's default on this CPU (`--runtime auto`: no native bf16, so both paths run fp32)"
            )
            notes.append(
                f"- ONNX Runtime, {role}. The fp32 forward is exported from the checkpoint, one graph per set size, "
                f"cached beside it: {figure} against {fmt(adopted['median_ms'])} ms for the adopted torch path, "
                f"after {fmt(r.get('setup_s'))} s of export and session start (a restart on the same checkpoint "
                "skips the export). tests/test_onnx_runtime.py keeps it equal to torch's; it is exported with "
                "torch's deprecated TorchScript exporter (its torch.export-based successor fails on this graph in "
                "torch 2.13)."
            )
    return notes


# The run's own share of the 1-minute load at the end of a step (minutes long, so the average covers it), beyond
# the cores: the bench is one process; a load test is the server (its model team and decode threads, overloaded on
# purpose at c=16 and 32) and the client beside it (measured: 2.9 at the end of `make performance`'s load test on
# 2 cores with nothing else running). Above that, others ran too. The start's average still remembers the minute
# before, so only the end's counts.
OWN_LOAD = {"bench": 0.75, "load test": 1.5}


def machine_quiet(meta: dict, loadtests: Sequence[dict]) -> tuple[bool, list, set[str]]:
    """(quiet, each step's (name, start, end) load averages, the other heavy processes seen) of a bench and its
    load tests."""
    cores = meta.get("affinity_cores", 2)
    others = set(meta.get("other_heavy_processes", []) + meta.get("other_heavy_processes_at_end", []))
    loads = [("bench", meta.get("load_average_at_start"), meta.get("load_average_at_end"))]
    for document in loadtests:
        m = document["meta"]
        others |= set(m.get("other_heavy_processes_at_start", []) + m.get("other_heavy_processes_at_end", []))
        loads.append(("load test", m.get("load_average_at_start"), m.get("load_average_at_end")))
    quiet = not others and all(end is not None and end[0] < cores + OWN_LOAD[name] for name, _, end in loads)
    return quiet, loads, others


def other_host(evals: Sequence[dict], cpu: str, bf16_native: bool | None = None) -> str:
    """ " (measured on HOST, DATE)" where the accuracy runs were not made on the bench's CPU, else "": a goal row
    must say when its figure comes from another machine. Two hosts of one CPU name differ where one has native bf16
    and the other not (`bf16_native`, where both record it): bf16 is then another code path."""

    def host(meta: dict) -> str:
        return meta.get("hardware", "?").split(" (")[0]

    def same(meta: dict) -> bool:
        native = meta.get("bf16_native")
        return host(meta) == cpu and (bf16_native is None or native is None or native == bf16_native)

    metas = [e["meta"] for e in evals]
    if not cpu or all(same(m) for m in metas):
        return ""
    labels = {
        (host(m) + ("" if m.get("bf16_native") is None else f", native bf16 {'yes' if m['bf16_native'] else 'no'}"),
         m.get("date", "?")[:10])
        for m in metas
    }  # fmt: skip
    return " (measured on " + "; ".join(f"{label}, {date}" for label, date in sorted(labels)) + ")"


def runtime_choice_note(ref: dict) -> str:
    """How runtime auto chose, where it measured (model/runtime_choice.py)."""
    timings = ref.get("runtime_timings_ms") or {}
    if not timings:
        return ""
    measured = ", ".join(f"{name} {fmt(ms)} ms" for name, ms in timings.items())
    return f" (runtime auto timed one set of 9 at start: {measured}; it serves the faster)"


def preprocess_notes(bench: dict) -> list[str]:
    """What torch's resize in the decode threads changed, from the preprocessing rows (same run, alternating)."""
    notes = []
    for size in ("640x480", "4000x3000"):
        rows = {r["path"]: r for r in bench.get("preprocess", []) if r["size"] == size}
        served = next((r for path, r in rows.items() if path.startswith("service (")), None)
        pillow = next((r for path, r in rows.items() if "Pillow's crop and resize (before)" in path), None)
        if served and pillow:
            notes.append(f"{size} {fmt(served['median_ms'])} ms against {fmt(pillow['median_ms'])} ms")
    if not notes:
        return []
    return [
        "- Decode threads crop and resize with torch's antialiased uint8 resize instead of Pillow's (the square "
        "snapped to whole pixels, the crop parameters those of the snapped square; pixels within a fraction of a "
        f"level of Pillow's, tested; torch's ops single-threaded in those threads): {'; '.join(notes)} "
        "(preprocessing table)."
    ]


def served_forward_context(ref: dict, runs_note: str = "") -> str:
    """How the served-forward figure was taken, the same call back to back (the throughput table's one set), and
    the other runs of the bench when there are some."""
    samples = ref.get("forward", {}).get("samples")
    one_set = next((t for t in ref.get("throughput", []) if t.get("sets") == 1), None)
    parts = []
    if samples:
        parts.append(f"median of {samples} calls, each after the request's decoding")
    if one_set:
        parts.append(f"back to back, without decoding between: {fmt(one_set['median_ms'])} ms")
    return f" ({'; '.join(parts)}{runs_note})" if parts or runs_note else ""


def served_forward_runs(bench: dict, repeats: Sequence[dict]) -> tuple[float | None, str]:
    """The served forward over this bench and the other runs of it kept beside (`--bench-repeats`): the median of
    the runs' medians, and each run's figure with the fp32 matmul speed its own roofline step measured, since this
    host's speed moves by tens of percent between runs an hour apart."""
    runs = [r for r in (bench, *repeats) if r.get("service_reference", {}).get("forward", {}).get("median_ms")]
    if not runs:
        return None, ""
    median = statistics.median(r["service_reference"]["forward"]["median_ms"] for r in runs)
    if len(runs) == 1:
        return median, ""
    described = []
    for r in runs:
        roofline = r.get("roofline", {}).get("fp32", {}).get("gflops_median")
        speed = f", fp32 matmul {fmt(roofline, 0)} GFLOP/s" if roofline else ""
        described.append(f"{fmt(r['service_reference']['forward']['median_ms'])} ms at {r['meta']['date']}{speed}")
    return median, f"; the median of {len(runs)} runs' medians: {'; '.join(described)}"


def with_and_without(loadtests: Sequence[dict], flag: str) -> tuple[dict | None, dict | None]:
    """The load test of the server's defaults and the one of the server run with `flag`."""
    default = next((d for d in loadtests if not d["meta"].get("serve_args")), None)
    flagged = next((d for d in loadtests if flag in (d["meta"].get("serve_args") or "")), None)
    return default, flagged


def closed_level(document: dict, transport: str, concurrency: int) -> dict | None:
    """A load test's closed-loop level at `concurrency` over `transport`, if it ran one."""
    found = level([document], transport, concurrency)
    return found[0] if found else None


def spin_notes(loadtests: Sequence[dict]) -> list[str]:
    """ONNX Runtime's spin-waiting within runs (opt-in) against the default under load, from their two load tests:
    c=1 latency and the server's inference per batch, c=16 images/s. Adopted only where both levels gain."""
    default, spin = with_and_without(loadtests, "--onnx-spin within-runs")
    if default is None or spin is None:
        return []
    parts, gains = [], []
    for transport in ("rest", "grpc"):
        one, one_spin = closed_level(default, transport, 1), closed_level(spin, transport, 1)
        many, many_spin = closed_level(default, transport, 16), closed_level(spin, transport, 16)
        if one and one_spin:
            infer = [r.get("server", {}).get("inference_per_batch", {}).get("mean_ms") for r in (one_spin, one)]
            parts.append(
                f"{transport.upper()} c=1 p50 {fmt(one_spin['latency_ms']['p50'])} ms against "
                f"{fmt(one['latency_ms']['p50'])} ms (inference {fmt(infer[0])} against {fmt(infer[1])} ms)"
            )
            gains.append(one_spin["latency_ms"]["p50"] < one["latency_ms"]["p50"])
        if many and many_spin:
            parts.append(
                f"{transport.upper()} c=16 {fmt(many_spin['images_per_s'])} images/s against "
                f"{fmt(many['images_per_s'])}"
            )
            gains.append(many_spin["images_per_s"] > many["images_per_s"])
    if not parts:
        return []
    verdict = "it gains at every level measured" if all(gains) else "it does not gain at every level, so it stays off"
    return [
        "- ONNX Runtime's spin-waiting within runs (`--onnx-spin within-runs`, ADEN_ONNX_SPIN) against the default "
        f"(no spinning), its own load test below: {'; '.join(parts)}; {verdict} (separate load tests: their "
        "end-to-end times differ by the drift above)."
    ]


def batch_window_notes(loadtests: Sequence[dict]) -> list[str]:
    """The incoming batch window (the default) against the fixed one, from their two load tests: the server's
    queue wait at c=1 and the batch size at c=16 (the server split; end-to-end times move with the drift)."""
    default, fixed = with_and_without(loadtests, "--batch-window fixed")
    if default is None or fixed is None:
        return []
    parts = []
    for transport in ("rest", "grpc"):
        one, one_fixed = closed_level(default, transport, 1), closed_level(fixed, transport, 1)
        many, many_fixed = closed_level(default, transport, 16), closed_level(fixed, transport, 16)
        queue = [r.get("server", {}).get("queue", {}).get("mean_ms") for r in (one, one_fixed) if r]
        if len(queue) == 2 and None not in queue:
            parts.append(f"{transport.upper()} c=1 queue wait {fmt(queue[0])} ms against {fmt(queue[1])} ms")
        batch = [r.get("server", {}).get("mean_batch_images") for r in (many, many_fixed) if r]
        if len(batch) == 2 and None not in batch:
            parts.append(
                f"{transport.upper()} c=16 batches of {fmt(batch[0])} images against {fmt(batch[1])}, "
                f"{fmt(many['images_per_s'])} images/s against {fmt(many_fixed['images_per_s'])}"
            )
    if not parts:
        return []
    return [
        "- The batching window waits only while other requests' images are being decoded (ADEN_BATCH_WINDOW="
        "incoming, the default): a lone request is computed at once instead of after max_queue_delay_ms. Against "
        f"the fixed window (`--batch-window fixed`, Triton's rule, its own load test below), server split: "
        f"{'; '.join(parts)} (separate load tests: their end-to-end times differ by the drift above)."
    ]


def _contention_case(bench: dict, prefix: str) -> dict | None:
    return next((r for r in bench.get("contention", {}).get("rows", []) if r["case"].startswith(prefix)), None)


def contention_notes(bench: dict) -> list[str]:
    """The measured reason a batch is slower inside the server, and what the decode threads' priority changed."""
    alone = _contention_case(bench, "forward alone")
    same = _contention_case(bench, "forward and decode at once, decode at the model's")
    low = _contention_case(bench, "forward and decode at once, decode at nice")
    busy = _contention_case(bench, "forward beside")
    serial = _contention_case(bench, "decode, then forward")
    if not (alone and same and low and busy and serial):
        return []
    c = bench["contention"]
    ms = lambda r, key="forward": fmt(r[key]["median_ms"])  # noqa: E731
    return [
        f"- A batch is slower inside a busy server than alone because the model shares the cores. On "
        f"{c['threads']} threads, {c['images']} images took {ms(alone)} ms alone, {ms(busy)} ms beside a thread "
        f"that kept {c['busy_share']:.0%} of one core busy outside the GIL, and {ms(same)} ms while the next batch's "
        f"JPEGs were decoded at the model's priority (contention table). Decode threads now run at nice 19 "
        f"(ADEN_PREPROCESS_NICE): {ms(low)} ms for the batch, {ms(low, 'span')} ms until both were done against "
        f"{ms(same, 'span')} ms.",
        f"- Decoding a batch and then computing it gave {fmt(serial['images_per_s'])} images/s, "
        f"{serial['images_per_s'] / alone['images_per_s']:.0%} of the forward alone ({fmt(alone['images_per_s'])}); "
        f"both at once with decoding at nice 19, {fmt(low['images_per_s'])} "
        f"({low['images_per_s'] / alone['images_per_s']:.0%}). That is about what a server on these cores keeps of "
        "the raw model's images/s once it decodes its own JPEGs, before any HTTP or gRPC work (the c=16 goal asks "
        f"{GOAL_THROUGHPUT_SHARE:.0%}).",
    ]


def compiled_at(bench: dict, n: int) -> dict | None:
    rows = [r for r in bench.get("compiled_forward", {}).get("rows", []) if r["n"] == n]
    return rows[0] if rows else None


def level(loadtests: Sequence[dict], transport: str, concurrency: int) -> tuple[dict, dict] | None:
    for document in loadtests:
        for row in document["levels"]:
            if row["transport"] == transport and row["mode"] == "closed" and row.get("concurrency") == concurrency:
                return row, document["meta"]
    return None


def mean_reference(before: dict, after: dict) -> dict:
    """The two references' medians averaged: what the goal ratios divide by."""
    keys = ("preprocess", "forward", "preprocess_plus_forward")
    mean = {key: (before[key]["median_ms"] + after[key]["median_ms"]) / 2 for key in keys}
    mean["throughput"] = [
        {"sets": b["sets"], "images": b["images"], "images_per_s": (b["images_per_s"] + a["images_per_s"]) / 2}
        for b, a in zip(before["throughput"], after["throughput"], strict=True)
    ]
    return mean


def raw_share(row: dict, reference: dict) -> tuple[float, float, float]:
    """(the level's mean batch in images, the raw model's images/s at that batch, the level's share of it)."""
    batch = row.get("server", {}).get("mean_batch_images", math.nan)
    raw = images_per_s_at(reference["throughput"], batch)
    return batch, raw, (row["images_per_s"] / raw if raw else math.nan)


def referenced_ratios(document: dict) -> list[str]:
    """One line per level timed against its own reference (`--reference-at`): the goals' ratios for this server."""
    lines = []
    for row in document["levels"]:
        if "reference" not in row:
            continue
        reference, _ = level_reference(row, {})
        batch, raw, share = raw_share(row, reference)
        head = f"- {row['transport'].upper()} c={row['concurrency']}: "
        if row["concurrency"] == 1:  # latency against one request's work; deeper levels queue by design
            pre_forward = reference["preprocess_plus_forward"]
            head += (
                f"end-to-end median {row['latency_ms']['p50'] / pre_forward:.2f}x the reference's preprocess + "
                f"forward ({fmt(pre_forward)} ms); "
            )
        lines.append(
            f"{head}images/s {share:.0%} of the raw model's at {fmt(batch)} images "
            f"({fmt(raw)}), the reference timed just before and after the level."
        )
    return [*lines, ""] if lines else []


def reference_drift(loadtests: Sequence[dict]) -> float | None:
    """The largest relative change of the service reference between its two timings around one level."""
    changes = []
    for document in loadtests:
        for row in document["levels"]:
            if "reference" in row:
                before, after = (
                    row["reference"][w]["preprocess_plus_forward"]["median_ms"] for w in ("before", "after")
                )
                changes.append(abs(after - before) / min(before, after))
    return max(changes) if changes else None


def level_reference(row: dict, bench_reference: dict) -> tuple[dict, str]:
    """What a load level's goal ratio divides by: the served model timed just before and after the level by the
    load test itself (`--reference-at`) where it was, else the bench's service reference, minutes apart."""
    if "reference" in row:
        before, after = row["reference"]["before"], row["reference"]["after"]
        spans = "/".join(fmt(r["preprocess_plus_forward"]["median_ms"]) for r in (before, after))
        return mean_reference(before, after), f"reference timed before/after the level: {spans} ms"
    flat = {
        key: ref["median_ms"] for key, ref in bench_reference.items() if isinstance(ref, dict) and "median_ms" in ref
    }
    return {**flat, "throughput": bench_reference.get("throughput", [])}, "the bench's reference"


SERVICE_CROPS = " + service crops"


def eval_variant(meta: dict) -> str:
    """An evaluation's row label: its precision, marked when the photos were cropped as the service does."""
    return meta.get("precision", "fp32") + (SERVICE_CROPS if meta.get("preprocess") == "service" else "")


def accuracy_rows(evals: Sequence[dict]) -> tuple[list[list], dict[str, float]]:
    """Per variant (precision, and `+ service crops` for `aden evaluate --preprocess service`) and split:
    Acc@5/15/30 averaged over N; and the largest |Acc@5 - fp32's| over N and splits."""
    by_precision = {eval_variant(e["meta"]): e for e in evals}
    rows, worst = [], {}
    reference = by_precision.get("fp32")
    for precision, result in by_precision.items():
        for split in ("seen", "unseen"):
            if split not in result:
                continue
            per_n = result[split]
            mean = {
                k: sum(r[k] for r in per_n.values()) / len(per_n) for k in ("rot_acc@5", "rot_acc@15", "rot_acc@30")
            }
            sets = sum(r["sets"] for r in per_n.values())
            delta = largest = math.nan
            if reference is not None and split in reference and precision != "fp32":
                diffs = [abs(per_n[n]["rot_acc@5"] - reference[split][n]["rot_acc@5"]) for n in per_n]
                mean_ref = sum(r["rot_acc@5"] for r in reference[split].values()) / len(reference[split])
                delta, largest = mean["rot_acc@5"] - mean_ref, max(diffs)
                worst[precision] = max(worst.get(precision, 0.0), abs(delta))
                worst[precision + ":max_over_n"] = max(worst.get(precision + ":max_over_n", 0.0), max(diffs))
            rows.append(
                [precision, split, mean["rot_acc@5"], delta, largest, mean["rot_acc@15"], mean["rot_acc@30"], sets]
            )
    return rows, worst


def render(
    bench: dict,
    loadtests: Sequence[dict],
    evals: Sequence[dict],
    peers: Sequence[dict] = (),
    geometry_costs: Sequence[dict] = (),
    streams: Sequence[dict] = (),
    repeats: Sequence[dict] = (),
) -> str:
    meta = bench["meta"]
    ref = bench.get("service_reference", {})
    served = ref.get("precision", "bf16")
    out = [
        "# Performance",
        "",
        "Written by `aden perf-report` from the JSON of `aden bench`, `aden loadtest` and `aden evaluate`;",
        "do not edit by hand. Regenerate: `make performance` (or the commands below).",
        "",
        f"- Bench: `{meta['command']}`, {meta['date']}, {meta['seconds']} s.",
        *(
            f"- Another run of the bench (the served forward's goal row only): `{r['meta']['command']}`, "
            f"{r['meta']['date']}."
            for r in repeats
        ),
        f"- Hardware: {meta['hardware']}; CPU quota {fmt(meta.get('cgroup_cpu_quota'))}, flags "
        f"{', '.join(meta.get('cpu_flags', []))}; bf16 native: {meta.get('bf16_native')}; torch {meta['torch']}.",
    ]
    for document in loadtests:
        m = document["meta"]
        out.append(f"- Load test: `{m['command']}`, {m['date']} (client: {m['client_hardware']}).")
    for result in evals:
        m = result["meta"]
        out.append(f"- Accuracy: `{m['command']}`, {m['date']} ({m['seconds']} s).")
    quiet, loads, others = machine_quiet(meta, loadtests)
    state = "quiet" if quiet else "LOADED: figures are not representative; rerun on an idle machine"
    described = "; ".join(f"{name} {start} -> {end}" for name, start, end in loads)
    seen = f"; other heavy processes seen: {sorted(others)}" if others else ""
    out.append(f"- Machine state: {state} (1/5/15-minute load averages, start -> end: {described}{seen}).")
    drift = reference_drift(loadtests)
    if drift is not None:
        out.append(
            f"- Drift: the service reference timed just before and just after one load level differed by up to "
            f"{drift:.0%} (preprocess + forward), the server idle both times: this machine's speed moves "
            "within a minute, so each ratio below is good to about that much."
        )
    out.append("- One machine's figures: compare ratios measured in one run, never absolute times across machines.")
    out.append("")

    # Goals.
    out += ["## Goals (issues 6 and 32)", ""]
    goals = []
    goal_ms = GOAL_FORWARD_MS["fp32" if served == "fp32" else "bf16"]
    served_forward, runs_note = served_forward_runs(bench, repeats)
    if served_forward is not None:
        goals.append(
            [
                f"the served forward, {ref.get('views', 9)} images ({ref.get('runtime', 'torch')}, {served}; "
                "service reference: preprocessed crops in, ranked poses out)",
                f"{fmt(served_forward)} ms" + served_forward_context(ref, runs_note),
                f"<= {goal_ms:.0f} ms",
                verdict(served_forward <= goal_ms),
            ]
        )
    cpu9 = forward_at(bench, "cpu", 9, 500, served)
    goals.append(
        [
            "cpu preset, 9 images, torch forward median (the forward sweep: random weights, no ranking)",
            f"{fmt(cpu9 and cpu9['median_ms'])} ms ({served})",
            f"<= {goal_ms:.0f} ms",
            verdict(None if cpu9 is None else cpu9["median_ms"] <= goal_ms),
        ]
    )
    onnx9 = next((r for r in bench.get("fast_path", []) if r["name"].startswith("ONNX Runtime")), None)
    if onnx9 is not None and "median_ms" in onnx9:
        goals.append(
            [
                "same, on ONNX Runtime (the service's default where the CPU has no native bf16), fast-path table",
                f"{fmt(onnx9['median_ms'])} ms (fp32)",
                f"<= {GOAL_FORWARD_MS['fp32']:.0f} ms",
                verdict(onnx9["median_ms"] <= GOAL_FORWARD_MS["fp32"]),
            ]
        )
    compiled9 = compiled_at(bench, 9)
    if compiled9 is not None:
        goals.append(
            [
                "same, with torch.compile (opt-in: ADEN_COMPILE=true)",
                f"{fmt(compiled9['compiled']['median_ms'])} ms (eager {fmt(compiled9['eager']['median_ms'])} ms "
                "in the same run)",
                f"<= {goal_ms:.0f} ms",
                verdict(compiled9["compiled"]["median_ms"] <= goal_ms),
            ]
        )
    for transport in ("rest", "grpc"):
        found = level(loadtests, transport, 1)
        reference, where = level_reference(found[0] if found else {}, ref)
        reference_ms = reference.get("preprocess_plus_forward")
        if found is None or reference_ms is None:
            goals.append([f"{transport.upper()} c=1, 9 JPEGs 640x480: end-to-end median", "-", "", verdict(None)])
            continue
        row, _ = found
        ratio = row["latency_ms"]["p50"] / reference_ms
        goals.append(
            [
                f"{transport.upper()} c=1, 9 JPEGs 640x480: end-to-end median / (preprocess + forward)",
                f"{fmt(row['latency_ms']['p50'])} ms / {fmt(reference_ms)} ms = {ratio:.2f}x ({where})",
                f"<= {GOAL_E2E_RATIO}x",
                verdict(ratio <= GOAL_E2E_RATIO),
            ]
        )
    for transport in ("rest", "grpc"):
        found = level(loadtests, transport, GOAL_CONCURRENCY)
        reference, where = level_reference(found[0] if found else {}, ref)
        if found is None or not reference.get("throughput"):
            goals.append([f"{transport.upper()} c={GOAL_CONCURRENCY}: images/s vs raw model", "-", "", verdict(None)])
            continue
        row, _ = found
        batch, raw, share = raw_share(row, reference)
        goals.append(
            [
                f"{transport.upper()} c={GOAL_CONCURRENCY}: images/s / raw model's at the same batch "
                f"({fmt(batch)} images)",
                f"{fmt(row['images_per_s'])} / {fmt(raw)} = {share:.0%} (p99 {fmt(row['latency_ms']['p99'])} ms; "
                f"{where})",
                f">= {GOAL_THROUGHPUT_SHARE:.0%}",
                verdict(share >= GOAL_THROUGHPUT_SHARE),
            ]
        )
    large = [r for r in bench.get("preprocess", []) if r["path"].startswith("service (") and r["size"] != "640x480"]
    if large:
        r = large[0]
        floor = [f["median_ms"] for f in bench["preprocess"] if f["size"] == r["size"] and "floor" in f["path"]]
        goals.append(
            [
                f"{r['size']} JPEG ({r['bytes'] / 1e6:.1f} MB) decode + crop + resize",
                f"{fmt(r['median_ms'])} ms" + (f" (the draft decode alone: {fmt(floor[0])} ms)" if floor else ""),
                f"<= {GOAL_DECODE_MS:.0f} ms",
                verdict(r["median_ms"] <= GOAL_DECODE_MS),
            ]
        )
    acc_rows, worst = accuracy_rows(evals)
    elsewhere = other_host(evals, meta.get("cpu", ""), meta.get("bf16_native"))
    # The rows are compared with fp32's at the same crops: one box mode (evaluations before --boxes: the mask box).
    boxes = shared_box_mode(evals) if evals else None
    if "bf16" in worst:
        goals.append(
            [
                f"bf16 Acc@5 vs fp32 (mean over N, worst split; {BOX_LABELS[boxes]})" + elsewhere,
                f"{worst['bf16']:.2f} points (largest single-N gap {worst['bf16:max_over_n']:.2f})",
                f"<= {GOAL_ACC_POINTS} points",
                verdict(worst["bf16"] <= GOAL_ACC_POINTS),
            ]
        )
    served = "bf16" + SERVICE_CROPS
    if served in worst:
        goals.append(
            [
                f"bf16 on the service's crops (its decoding and resize) Acc@5 vs fp32 on the recipe's "
                f"({BOX_LABELS[boxes]})" + elsewhere,
                f"{worst[served]:.2f} points (largest single-N gap {worst[served + ':max_over_n']:.2f})",
                f"<= {GOAL_ACC_POINTS} points",
                verdict(worst[served] <= GOAL_ACC_POINTS),
            ]
        )
    goals.append(["H100, 9 images", "no GPU was lent to this run", "< 10 ms", verdict(None)])
    if not quiet:  # a verdict from a loaded machine's timings says nothing about the code
        for goal in goals:
            if goal[3] != verdict(None) and not goal[0].startswith("bf16"):
                goal[3] += " (machine loaded: invalid)"
    out += table(["goal", "measured", "bound", "verdict"], goals)

    out += [
        "What these measurements changed in the code (the figures are in the tables below):",
        "",
        "- REST answers on keep-alive connections waited for the client's delayed ACK (Nagle): asyncio sets",
        "  TCP_NODELAY only on accepted sockets whose protocol number says TCP, and the listener was made with 0",
        "  (service/server.py; tested in tests/perf/test_fast_path.py).",
        "- ImageNet normalisation and the request's crop stack ran torch ops from the decode threads and the event",
        "  loop, each starting torch's intra-op threads beside the model's own; on 2 cores they stalled. Now numpy,",
        "  and the normalisation has since moved to the model's thread: decode threads hand over uint8 pixels.",
        "- The heads stay fp32: bf16 heads (bf16-all below) change the discriminator's top-1 among near-equal logits.",
        "- Exact rewrites: the generator's first layer split per image and per query, two discriminator layers folded",
        "  into one, the backbone's frozen BatchNorms folded into its convolutions (fast-path table).",
        "- On a CPU without native bf16 (issue 32) the service runs ONNX Runtime's fp32 graph where it is measured",
        "  faster at start (runtime auto), and the modes' greedy grouping loops once a mode instead of once a",
        "  hypothesis: the calibrated softmax is flat, so hundreds of hypotheses share about a hundred modes",
        "  (model/modes.py; the ranking row of the stage profile below).",
        "- The model thread normalises a request's crops in numpy (model/preprocess.py): torch's in-place ops woke",
        "  its OpenMP team, whose threads then spin-waited on the cores beside ONNX Runtime's own (the same bits).",
    ]
    out += contention_notes(bench)
    out += preprocess_notes(bench)
    out += batch_window_notes(loadtests)
    out += spin_notes(loadtests)
    out += alternatives_notes(bench)
    out.append("")

    # Roofline.
    out += ["## Matmul roofline (same run)", ""]
    out += table(
        ["dtype", "size", "best GFLOP/s", "median GFLOP/s", "threads"],
        [
            [r["dtype"], r["size"], r["gflops_best"], r["gflops_median"], r["threads"]]
            for r in bench["roofline"].values()
        ],
    )
    out += profile_report.section(bench, table, fmt)
    out += profile_report.ort_section(bench, table, fmt)

    # Forward sweeps.
    if bench.get("forward"):
        out += [
            "## Model forward",
            "",
            "One set of N images (random weights), inference mode, channels_last; GFLOP counted by "
            "torch.utils.flop_counter (matmuls and convolutions). bf16 = backbone and fusion in bf16, heads in fp32 "
            "(served); bf16-all = heads too. `% fp32` / `% bf16`: share of the matmul roofline of that dtype.",
            "",
        ]
        for preset in dict.fromkeys(r["preset"] for r in bench["forward"]):
            for sweep, key in (("n", "n"), ("m", "m")):
                rows = [r for r in bench["forward"] if r["preset"] == preset and r["sweep"] == sweep]
                if not rows:
                    continue
                fixed = f"M = {rows[0]['m']}" if sweep == "n" else f"N = {rows[0]['n']}"
                out += [f"### {preset}: latency vs {key.upper()} ({fixed})", ""]
                out += table(
                    [
                        key.upper(),
                        "precision",
                        "median ms",
                        "p90 ms",
                        "images/s",
                        "GFLOP",
                        "GFLOP/s",
                        "% fp32",
                        "% bf16",
                    ],
                    [
                        [
                            r[key],
                            r["precision"],
                            r["median_ms"],
                            r["p90_ms"],
                            r["images_per_s"],
                            r["gflop"],
                            r["gflops_per_s"],
                            100 * r["of_fp32_roofline"],
                            100 * r["of_bf16_roofline"] if "of_bf16_roofline" in r else "-",
                        ]
                        for r in rows
                    ],
                )

    if bench.get("heads"):
        out += ["## Heads: ADen's generator + discriminator against the grid baseline", ""]
        out += table(
            ["preset", "N", "heads in", "ADen M", "ADen median ms", "grid size", "grid median ms", "grid / ADen"],
            [
                [
                    h["preset"],
                    h["n"],
                    h["heads_precision"],
                    h["m"],
                    h["aden_heads"]["median_ms"],
                    h["grid_size"],
                    h["grid"]["median_ms"],
                    f"{h['grid_over_aden']:.0f}x",
                ]
                for h in bench["heads"]
            ],
        )

    if bench.get("preprocess"):
        out += [
            "## Preprocessing: decode + crop + resize of one JPEG",
            "",
            "The service decodes JPEGs in Pillow's draft mode (the DCT scales by 1/2..1/8 while decoding) when the "
            "crop still gets the model's input size, crops and resizes with torch's antialiased uint8 resize (the "
            "'Pillow' row is the same decode with Pillow's), and hands the model uint8 pixels: the ImageNet "
            "normalisation runs in the model's thread for a request's crops at once (the 'normalisation' row did "
            "it here, per image). The full decode is Pillow's crop and resize without the reduction; the draft "
            "decode alone (no crop, resize or copy) is what libjpeg-turbo's entropy decoding of the file costs, "
            "the floor of the service's path. Timed in one thread set up as the service's decode threads are.",
            "",
        ]
        out += table(
            ["photo", "bytes", "path", "median ms", "p90 ms"],
            [[r["size"], r["bytes"], r["path"], r["median_ms"], r["p90_ms"]] for r in bench["preprocess"]],
        )

    if bench.get("fast_path"):
        out += ["## Fast path: one change at a time (served checkpoint, 9 images)", ""]
        out += table(
            ["configuration", "threads", "median ms", "p90 ms", "setup s", "first call s", "speed-up vs first row"],
            [
                [
                    r["name"],
                    r["threads"],
                    r.get("median_ms"),
                    r.get("p90_ms"),
                    r.get("setup_s"),
                    r.get("first_call_s"),
                    f"{r['speedup']:.2f}x" if "speedup" in r else r.get("error", "-"),
                ]
                for r in bench["fast_path"]
            ],
        )

    out += ort_options_report.section(bench, table, fmt)
    compiled = bench.get("compiled_forward")
    if compiled:
        out += [
            "## torch.compile (opt-in) against the adopted path",
            "",
            "The served checkpoint, one set of N images, the adopted path eager and with each part compiled with "
            "dynamic shapes (model/fast_path.py: compile_model), timed alternately in one run. The service's warm-up "
            f"(one set, then two) compiled {compiled['graphs_after_warmup']} graphs in "
            f"{fmt(compiled['warmup_compile_s'])} s; the N below added "
            f"{compiled['graphs_at_end'] - compiled['graphs_after_warmup']} more.",
            "",
        ]
        out += table(
            ["N", "precision", "eager median ms", "compiled median ms", "compiled p90 ms", "speed-up"],
            [
                [
                    r["n"],
                    r["precision"],
                    r["eager"]["median_ms"],
                    r["compiled"]["median_ms"],
                    r["compiled"]["p90_ms"],
                    f"{r['speedup']:.2f}x",
                ]
                for r in compiled["rows"]
            ],
        )

    if ref:
        out += [
            "## Service reference: one request without a transport",
            "",
            f"{ref['views']} JPEGs of 640x480 decoded in a pool of {ref['workers']} threads (as the engine does), "
            f"then one model call with ranking; {ref['preset']} checkpoint, {ref['precision']}, runtime "
            f"{ref.get('runtime', 'torch')}{runtime_choice_note(ref)}.",
            "",
        ]
        out += table(
            ["stage", "median ms", "p90 ms"],
            [
                [name, ref[key]["median_ms"], ref[key]["p90_ms"]]
                for name, key in (
                    ("preprocess", "preprocess"),
                    ("forward + ranking", "forward"),
                    ("preprocess + forward (the goals' reference)", "preprocess_plus_forward"),
                )
            ],
        )
        out += table(
            ["sets per call", "images", "median ms", "images/s"],
            [[t["sets"], t["images"], t["median_ms"], t["images_per_s"]] for t in ref["throughput"]],
        )

    if bench.get("contention"):
        c = bench["contention"]
        out += [
            "## Contention: the model call beside the server's other work",
            "",
            f"One batch of the served model ({c['sets']} sets of {c['views']} JPEGs of 640x480, {c['precision']}, "
            f"{c['threads']} threads), and the next batch's JPEGs decoded in a pool of {c['workers']} threads "
            "(perf/contention.py). Cases alternate round by round. Span: until everything in the case was done; "
            "forward: the model call within it.",
            "",
        ]
        out += table(
            ["case", "span median ms", "forward median ms", "images/s over the span"],
            [
                [r["case"], r["span"]["median_ms"], r.get("forward", {}).get("median_ms"), r["images_per_s"]]
                for r in c["rows"]
            ],
        )

    for document in loadtests:
        m = document["meta"]
        out += [
            f"## Load test ({', '.join(sorted({r['transport'] for r in document['levels']}))}): "
            f"{m['views']} views of {m.get('size') or 'given photos'}"
            + (f", server flags `{m['serve_args']}`" if m.get("serve_args") else ", server defaults"),
            "",
            f"Closed loop: C clients back to back; open loop: {m['arrivals']} arrivals, latency from the scheduled "
            f"send. Each level: at most {m['requests_per_level']} requests or {m['seconds_per_level']} s, after "
            f"{m['warmup']} unrecorded. Server split: difference of /metrics before and after the level "
            "(means per request; inference per batch). The load generator runs on the same machine as the server: its "
            "CPU per request is the last column.",
            "",
            f"Measured on {m.get('client_hardware', 'an unrecorded host')}, {m.get('date', 'undated')}.",
            "",
        ]
        rows = []
        for r in document["levels"]:
            s = r.get("server", {})
            rows.append(
                [
                    r["transport"],
                    f"c={r['concurrency']}" if r["mode"] == "closed" else f"{r['rate']}/s",
                    r["requests"],
                    ",".join(f"{k}:{v}" for k, v in r["errors"].items()) or "0",
                    r["sets_per_s"],
                    r["images_per_s"],
                    r["latency_ms"]["p50"],
                    r["latency_ms"]["p90"],
                    r["latency_ms"]["p95"],
                    r["latency_ms"]["p99"],
                    s.get("queue", {}).get("mean_ms"),
                    s.get("preprocess", {}).get("mean_ms"),
                    s.get("inference_per_batch", {}).get("mean_ms"),
                    s.get("mean_batch_images"),
                    1000 * r["client_cpu_s_per_request"],
                ]
            )
        out += table(
            [
                "transport",
                "level",
                "requests",
                "errors",
                "sets/s",
                "images/s",
                "p50 ms",
                "p90 ms",
                "p95 ms",
                "p99 ms",
                "queue ms",
                "preprocess ms",
                "inference/batch ms",
                "batch images",
                "client CPU ms/request",
            ],
            rows,
        )
        out += referenced_ratios(document)

    if acc_rows:
        out += [
            "## Accuracy by precision (same harness, `aden evaluate --precision`)",
            "",
            "Pairwise rotation accuracy (%) averaged over N; Δ: the row's Acc@5 minus fp32's. A bounded subset "
            "(`--max-sequences`), so small differences are within sampling noise of a few pairs. 'service crops': "
            "the photo files cropped as the service does (`--preprocess service`: its decoding, snapped square "
            "and torch's resize), where the other rows use the training recipe's Pillow crop.",
            "",
            "Measured on "
            + "; ".join(
                sorted(
                    {
                        f"{e['meta'].get('hardware', 'an unrecorded host')}, {e['meta'].get('date', '')[:10]}"
                        for e in evals
                    }
                )
            )
            + ".",
            "",
            BOX_NOTES[boxes],
            "",
        ]
        out += table(
            ["precision", "split", "Acc@5", "Δ Acc@5", "largest abs Δ at one N", "Acc@15", "Acc@30", "sets (all N)"],
            acc_rows,
        )
    out += peer_report.section(peers, table, fmt)
    out += geometry_cost_report.section(geometry_costs, table, fmt)
    out += stream_report.section(streams, table, fmt)
    return "\n".join(out).rstrip() + "\n"


def run(args: argparse.Namespace) -> int:
    bench = json.loads(args.bench.read_text())
    loadtests = [json.loads(p.read_text()) for p in args.loadtest]
    evals = [json.loads(p.read_text()) for p in args.eval]
    peers = [json.loads(p.read_text()) for p in args.peer]
    geometry_costs = [json.loads(p.read_text()) for p in args.geometry_cost]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    streams = [json.loads(p.read_text()) for p in args.stream]
    repeats = [json.loads(p.read_text()) for p in args.bench_repeats]
    args.out.write_text(render(bench, loadtests, evals, peers, geometry_costs, streams, repeats))
    print(f"wrote {args.out}")
    return 0

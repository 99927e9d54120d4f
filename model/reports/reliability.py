"""docs/reliability.md from the figures the reliability tests measured (never typed by hand).

    ADEN_RELIABILITY_JSON=runs/reliability/figures.json pytest -m 'slow or not slow' tests/service/...
    python -m model.reports.reliability runs/reliability/figures.json --out docs/reliability.md

`make reliability` runs both. A figure that no test recorded is reported as missing, not invented.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

# What each test proves without a figure of its own; the figures below come from the JSON.
COVERAGE = [
    ("API keys", "tests/service/test_security.py", "401 / UNAUTHENTICATED without or with a wrong key (Bearer, "
     "X-API-Key, gRPC metadata), before the body is read; exemptions only as configured; every key compared"),
    ("TLS", "tests/service/test_security.py", "HTTPS and gRPC TLS with generated certificates; mutual TLS "
     "refuses clients without a certificate, or with one from another CA, on both transports"),
    ("Limits", "tests/service/test_limits.py", "413 on a declared and on a chunked body while it arrives "
     "(an endless one cut off by http_linger_s), 408 on a slow upload, idle and slowloris connections closed, "
     "gRPC receive limit = request limit"),
    ("Disconnects", "tests/service/test_overload_and_deadlines.py", "clients that leave and cancelled gRPC "
     "calls: their work is never computed; no task, thread or socket is left"),
    ("Failing batch", "tests/service/test_overload_and_deadlines.py", "both requests of a failing batch get "
     "500 / INTERNAL, the next batch succeeds, readiness stays 200"),
    ("Bad checkpoint", "tests/service/test_lifecycle.py", "missing, corrupt or truncated checkpoint: a clear "
     "error, exit 2, neither port opened"),
]  # fmt: skip


def _get(run: dict[str, Any] | None, key: str, unit: str = "") -> str:
    if run is None or key not in run:
        return "not measured"
    return f"{run[key]}{unit}"


def _header(document: dict[str, Any]) -> list[str]:
    hw = document.get("hardware", {})
    runs = document.get("runs", {})
    commands = sorted({run.get("command", "") for run in runs.values()})
    commits = sorted({run.get("commit", "") for run in runs.values()})
    return [
        "# Reliability and security",
        "",
        "Written by `model/reports/reliability.py` from the figures the tests measured and recorded "
        "(`make reliability`); no number here is typed by hand.",
        "",
        f"- Command: {'; '.join(f'`{c}`' for c in commands) or 'unknown'}",
        f"- Commit: {', '.join(commits) or 'unknown'}",
        f"- Hardware: {hw.get('cpu', '?')}, {hw.get('cores', '?')} cores, {hw.get('memory_gib', '?')} GiB; "
        f"{hw.get('platform', '?')}; Python {hw.get('python', '?')}, torch {hw.get('torch', '?')}",
        *_load_lines(hw, runs),
        "- Servers under test: real `aden serve` processes on loopback with the tiny test model; for load, "
        "every model call sleeps a fixed extra time so that capacity is known whatever else the machine runs.",
        "",
    ]


def _load_lines(hw: dict[str, Any], runs: dict[str, Any]) -> list[str]:
    """The load average each pytest run was measured under (one line when all were measured under one)."""
    loads = {}
    for run in runs.values():
        start = run.get("load_average_at_start", hw.get("load_average_at_start"))
        loads.setdefault(run.get("command", ""), (start, run.get("load_average_at_end", hw.get("load_average_at_end"))))
    shared = "The machine was shared with other work, so latencies are upper bounds of what the service itself costs."
    if len(set(map(str, loads.values()))) <= 1:
        start, end = next(iter(loads.values()), (hw.get("load_average_at_start"), hw.get("load_average_at_end")))
        return [f"- Load average (1, 5, 15 min) at the start and the end of the run: {start} and {end}. {shared}"]
    lines = [f"- Load average (1, 5, 15 min) at the start and the end of each run. {shared}"]
    lines += [f"  - `{command}`: {start} and {end}" for command, (start, end) in sorted(loads.items())]
    return lines


def _corpus(run: dict[str, Any] | None) -> list[str]:
    lines = ["## Bad input", ""]
    if run is None:
        return [*lines, "Not measured in this run.", ""]
    lines += [
        f"{run['cases']} cases ({run['rest_cases']} over REST, {run['grpc_cases']} over gRPC) from "
        "`tests/service/test_bad_inputs.py`: each answered with its status and an actionable message, and "
        "the server served normally afterwards (no 500 / INTERNAL counted).",
        "",
        "| figure | value |",
        "|---|---|",
        f"| server RSS after warm-up | {run['baseline_rss_mib']} MiB |",
        f"| server peak RSS during the corpus (VmHWM) | {run['peak_rss_mib']} MiB |",
        f"| peak over warm-up | {run['peak_over_baseline_mib']} MiB (test bound {run['bound_mib']:g} MiB) |",
        f"| limits | {', '.join(f'{k} = {v:,}' for k, v in run['limits'].items())} |",
        "",
    ]
    return lines


def _fuzz(short: dict[str, Any] | None, long: dict[str, Any] | None) -> list[str]:
    lines = ["## Fuzzing", ""]
    lines.append(
        "hypothesis on the decode-and-validate path (`tests/service/test_fuzz.py`: mutated JPEG, PNG and "
        "WebP, random bytes, boxes; form fields; the streaming multipart reader): only ServiceErrors with a "
        "4xx status, or a finite crop. schemathesis (positive and negative cases) against `/openapi.json`:"
    )
    lines.append("")
    for name, run in (("default run", short), ("long run (slow)", long)):
        if run is None:
            lines.append(f"- {name}: not run")
            continue
        total = sum(run["statuses"].values())
        server_errors = sum(n for k, n in run["statuses"].items() if k.rsplit(" ", 1)[1].startswith("5"))
        lines.append(
            f"- {name}: {total} generated requests, {run['examples_per_operation']} examples per operation; "
            f"5xx: {server_errors} (the only 5xx allowed is 504 for a request whose own deadline passed)"
        )
        lines.append("")
        lines.append("  | operation and status | requests |")
        lines.append("  |---|---|")
        lines += [f"  | {k} | {n} |" for k, n in sorted(run["statuses"].items())]
    return [*lines, ""]


def _overload(run: dict[str, Any] | None) -> list[str]:
    lines = ["## Overload (4x capacity)", ""]
    if run is None:
        return [*lines, "Not measured in this run.", ""]
    lines += [
        f"Open-loop load at {run['offered_rps']} requests/s for {run['seconds']:g} s against a server whose "
        f"measured capacity is {run['capacity_rps']} requests/s (model call + {run['model_delay_s']} s, "
        f"max_queue_requests = {run['max_queue_requests']}), half REST, half gRPC. "
        f"{run['requests']} requests: {run['accepted']} answered 200 / OK, {run['shed']} shed with 429 / "
        "RESOURCE_EXHAUSTED, nothing else; the server counted exactly one answer per request.",
        "",
        "| figure | value |",
        "|---|---|",
        f"| shed, server side (arrival to answer), p50 / p99 | {run['shed_server_side_p50_ms']} ms / "
        f"{run['shed_server_side_p99_ms']} ms |",
        f"| shed, as the client saw it, p50 / p99 / max | {run['shed_p50_ms']} / {run['shed_p99_ms']} / "
        f"{run['shed_max_ms']} ms |",
        f"| shed p99 by transport (client) | REST {_get(run, 'shed_p99_ms_rest', ' ms')}, "
        f"gRPC {_get(run, 'shed_p99_ms_grpc', ' ms')} |",
        f"| accepted, p50 / p99 (client) | {run['accepted_p50_ms']} ms / {run['accepted_p99_ms']} ms "
        f"(test bound {run['accepted_bound_ms']} ms) |",
        f"| goodput | {run['goodput_rps']} requests/s |",
        "",
    ]
    return lines


def _soak(run: dict[str, Any] | None) -> list[str]:
    lines = ["## Soak (80 % of capacity, slow test)", ""]
    if run is None:
        return [*lines, "Not run (`pytest -m slow tests/service/test_load.py`).", ""]
    lines += [
        f"{run['seconds']:g} s at {run['offered_rps']} requests/s (capacity {run['capacity_rps']}): "
        f"{run['requests']} requests, {run['errors']} errors.",
        "",
        "| figure | value |",
        "|---|---|",
        f"| server RSS, mean of the first / last minute | {run['rss_first_minute_mib']} / "
        f"{run['rss_last_minute_mib']} MiB (growth {run['rss_growth_mib']} MiB; max {run['rss_max_mib']} MiB) |",
        f"| open file descriptors, before / after | {run['open_fds'][0]} / {run['open_fds'][1]} |",
        f"| threads, before / after | {run['threads'][0]} / {run['threads'][1]} |",
        "",
        "| window from | requests | p50 | p99 |",
        "|---|---|---|---|",
    ]
    lines += [f"| {w['from_s']:g} s | {w['requests']} | {w['p50_ms']} ms | {w['p99_ms']} ms |" for w in run["windows"]]
    return [*lines, ""]


def _sigterm(run: dict[str, Any] | None) -> list[str]:
    lines = ["## SIGTERM under load", ""]
    if run is None:
        return [*lines, "Not measured in this run.", ""]
    after = ", ".join(f"{status}: {n}" for status, n in run["after_signal"].items())
    lines += [
        f"{run['requests']} requests from a closed loop over both transports; SIGTERM after 2 s. "
        f"{run['in_flight_at_signal']} were in flight at the signal; every request sent before it was "
        f"answered 200 / OK ({run['answered_ok_before_signal']}). After the signal: {after} "
        f"(503 during the {run['shutdown_delay_s']:g} s shutdown delay, then refused connections).",
        "",
        f"Exit code {run['exit_code']}, {run['drain_s']} s after SIGTERM (grace period {run['grace_s']:g} s).",
        "",
    ]
    return lines


def _early_answers(runs: dict[str, Any]) -> list[str]:
    lines = ["## Early answers: the lingering close", ""]
    answers = {name.split("/", 1)[1]: run for name, run in runs.items() if name.startswith("early_answer/")}
    if not answers:
        return [*lines, "Not measured in this run.", ""]
    lines += [
        "An answer sent before its request's body arrived (413 from the image or body limit, 401 without a key) "
        "closes the connection only after reading and dropping the rest of the body (at most `http_linger_bytes`, "
        "`http_linger_s`), so clients that write their whole body before reading get the answer "
        "(`tests/service/test_lingering_close.py`, the production limits: 10 MiB an image, 64 MiB a body):",
        "",
        "| scheme / client / case | body | answer | client's time |",
        "|---|---|---|---|",
    ]
    for name, run in sorted(answers.items()):
        lines.append(f"| {name} | {run['body_mb']:g} MB | {run['status']} | {run['seconds']} s |")
    lines.append("")
    control, bound = runs.get("early_answer_without_linger"), runs.get("linger_byte_bound")
    if control is not None:
        lines.append(
            f"Without the lingering close (`http_linger_bytes=0`) the same {control['client']} request ended in "
            f"{control['error']}."
        )
    if bound is not None:
        lines.append(
            f"A body past the bound (http_linger_bytes = {bound['linger_bytes']:,}, {bound['declared_bytes']:,} bytes "
            f"declared): the 413 was readable, and the connection was cut when the client had sent "
            f"{bound['sent_before_cut']:,} bytes (the bound plus what the socket buffers held)."
        )
    return [*lines, ""]


def _grpc_limits(runs: dict[str, Any]) -> list[str]:
    lines = ["## gRPC: slow messages and caps", ""]
    clock, conns, streams = (runs.get(k) for k in ("grpc_message_clock", "grpc_connection_cap", "grpc_stream_cap"))
    if clock is None and conns is None and streams is None:
        return [*lines, "Not measured in this run.", ""]
    lines.append("From `tests/service/test_grpc_limits.py`, on real servers:")
    lines.append("")
    if clock is not None:
        lines.append(
            f"- Message clock (`upload_timeout_s` = {clock['upload_timeout_s']:g} s from the call's start): a call "
            f"whose request ({clock['bytes_declared']:,} bytes declared) arrived at {clock['bytes_per_s']:,} bytes/s "
            f"was answered {clock['status']} after {clock['answered_after_s']} s, when {clock['bytes_sent']:,} bytes "
            "had come; a message sent whole is untouched."
        )
    if conns is not None:
        lines.append(
            f"- Connection cap (`grpc_max_connections` = {conns['cap']}): {conns['accepted']} connections served, "
            f"the next one refused ({conns['refused_code']} after {conns['refused_after_ms']} ms: closed as it is "
            f"accepted); once one closed, a new connection was served {conns['slot_reused_after_ms']} ms later."
        )
    if streams is not None:
        lines.append(
            f"- Calls per connection (`grpc_max_streams_per_connection` = {streams['streams_per_connection']}, "
            f"advertised as HTTP/2 SETTINGS_MAX_CONCURRENT_STREAMS = {streams['advertised']}): a call behind a "
            f"stalled one on the same connection waited {streams['queued_behind_stalled_s']} s (until the clock cut "
            f"the stalled call); on a connection of its own it took {streams['own_connection_s']} s."
        )
    return [*lines, ""]


def render(document: dict[str, Any]) -> str:
    runs = document.get("runs", {})
    lines = _header(document)
    lines += _corpus(runs.get("bad_input_corpus"))
    lines += _fuzz(runs.get("schemathesis"), runs.get("schemathesis_long"))
    lines += _overload(runs.get("overload"))
    lines += _soak(runs.get("soak"))
    lines += _sigterm(runs.get("sigterm_under_load"))
    lines += _early_answers(runs)
    lines += _grpc_limits(runs)
    lines += ["## Covered by tests without a figure", "", "| area | tests | what they assert |", "|---|---|---|"]
    lines += [f"| {area} | `{path}` | {what} |" for area, path, what in COVERAGE]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("figures", type=Path, help="the JSON the tests wrote ($ADEN_RELIABILITY_JSON)")
    parser.add_argument("--out", type=Path, default=Path("docs/reliability.md"))
    args = parser.parse_args(argv)
    if not args.figures.exists():
        print(f"{args.figures} does not exist: run `make reliability`", file=sys.stderr)
        return 2
    args.out.write_text(render(json.loads(args.figures.read_text())))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

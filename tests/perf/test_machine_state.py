"""docs/performance.md's verdict on the machine's state (perf/report.py machine_quiet): a load test's own load is
not someone else's; and a goal row measured on another machine says so (other_host)."""

from __future__ import annotations

from perf.report import machine_quiet, other_host


def bench_meta(end: float, others: list[str] | None = None) -> dict:
    return {
        "affinity_cores": 2,
        "load_average_at_start": [1.0, 1.0, 1.0],
        "load_average_at_end": [end, 1.0, 1.0],
        "other_heavy_processes": others or [],
    }


def loadtest(end: float, others: list[str] | None = None) -> dict:
    meta = {"load_average_at_start": [1.5, 1.0, 1.0], "load_average_at_end": [end, 2.0, 2.0]}
    return {"meta": {**meta, "other_heavy_processes_at_end": others or []}}


def test_a_load_tests_own_client_and_server_do_not_mark_the_machine_loaded():
    quiet, loads, others = machine_quiet(bench_meta(1.7), [loadtest(2.9)])
    assert quiet
    assert not others
    assert [name for name, _, _ in loads] == ["bench", "load test"]


def test_a_busy_bench_an_overloaded_host_or_another_process_do():
    assert not machine_quiet(bench_meta(2.9), [loadtest(2.9)])[0]  # the bench is one process
    assert not machine_quiet(bench_meta(1.7), [loadtest(3.6)])[0]
    quiet, _, others = machine_quiet(bench_meta(1.7), [loadtest(2.0, ["aden train (pid 7)"])])
    assert not quiet
    assert others == {"aden train (pid 7)"}


def test_a_figure_from_another_machine_names_it():
    xeon = "Intel(R) Xeon(R) Processor (2 cores, 1 torch threads)"
    evals = [{"meta": {"hardware": xeon, "date": "2026-12-14T01:00"}}]
    assert other_host(evals, "AMD EPYC") == " (measured on Intel(R) Xeon(R) Processor, 2026-12-14)"
    assert other_host(evals, "Intel(R) Xeon(R) Processor") == ""
    assert other_host([], "AMD EPYC") == ""


def test_one_cpu_name_with_and_without_native_bf16_is_two_machines():
    evals = [
        {"meta": {"hardware": "AMD EPYC (2 cores, 1 torch threads)", "date": "2026-12-24T22:00", "bf16_native": True}}
    ]
    assert other_host(evals, "AMD EPYC", bf16_native=False) == " (measured on AMD EPYC, native bf16 yes, 2026-12-24)"
    assert other_host(evals, "AMD EPYC", bf16_native=True) == ""
    assert other_host(evals, "AMD EPYC") == ""  # a bench that does not record it: the name decides
    unrecorded = [{"meta": {"hardware": "AMD EPYC (2 cores, 1 torch threads)", "date": "2026-12-14T01:00"}}]
    assert other_host(unrecorded, "AMD EPYC", bf16_native=False) == ""

"""What the machine offers the model: CPU name, usable cores under a cgroup quota, native bf16, a one-line summary.

Docs written from measured runs name the machine with `describe_hardware()`; the predictor and the
service size their threads with `available_cpus()` and pick bf16 with `bf16_supported()`.
"""

from __future__ import annotations

import logging
import os
import platform
import sys
import threading
from pathlib import Path

import torch

# Where the cgroup filesystem is mounted; ADEN_CGROUP_ROOT moves it (tests, docker/entrypoint.sh does the same).
_CGROUP_ROOT = Path(os.environ.get("ADEN_CGROUP_ROOT", "/sys/fs/cgroup"))


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_flags() -> set[str]:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def bf16_supported() -> bool:
    """True on CPUs with native bfloat16 matmuls (AMX or AVX512-BF16), or on a CUDA GPU that has them.

    Elsewhere bf16 is emulated and slower than fp32, so callers fall back to fp32.
    """
    if torch.cuda.is_available():
        return torch.cuda.is_bf16_supported()
    flags = cpu_flags()
    return "amx_bf16" in flags or "avx512_bf16" in flags


def cgroup_cpu_quota(root: Path = _CGROUP_ROOT) -> float | None:
    """The CPU quota in cores (quota / period) of this process's cgroup, v2 or v1; None when unlimited.

    cgroup v2: `cpu.max` holds "quota period" or "max period". cgroup v1: `cpu/cpu.cfs_quota_us` (-1 when
    unlimited) and `cpu/cpu.cfs_period_us`. Inside a container the process's own cgroup is the mounted root.
    """
    candidates = [(root / "cpu.max", None), (root / "cpu" / "cpu.cfs_quota_us", root / "cpu" / "cpu.cfs_period_us")]
    for quota_file, period_file in candidates:
        try:
            if period_file is None:
                quota, period = quota_file.read_text().split()[:2]
            else:
                quota, period = quota_file.read_text().strip(), period_file.read_text().strip()
        except (OSError, ValueError):
            continue
        if quota in ("max", "-1"):
            return None
        try:
            return int(quota) / int(period)
        except (ValueError, ZeroDivisionError):
            continue
    return None


def available_cpus(root: Path = _CGROUP_ROOT) -> int:
    """Cores this process may use: the cgroup CPU quota (rounded down, at least 1) when set, else the affinity mask.

    Sizing torch's threads to every core of a node under a smaller quota causes throttling
    (pytorch/serve #1138), so the quota wins.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    quota = cgroup_cpu_quota(root)
    if quota is not None:
        cores = min(cores, max(1, int(quota)))
    return max(1, cores)


def lower_thread_priority(nice: int) -> bool:
    """Raises the calling thread's nice value to `nice` (Linux: a thread is a task with its own nice value).

    The service runs its decode threads at a low priority, so that on a CPU server the model's intra-op
    threads keep their cores; decoding fills the gaps (docs/performance.md, contention). Returns False
    where the platform has no per-thread priority; raising one's own nice needs no privilege.
    """
    if nice <= 0 or not sys.platform.startswith("linux"):
        return False
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, max(nice, os.getpriority(os.PRIO_PROCESS, tid)))
    except OSError as error:  # a sandbox that forbids it: run at the inherited priority, never fail the pool
        logging.getLogger("aden.hardware").warning("cannot lower this thread's priority: %s", error)
        return False
    return True


def describe_hardware() -> str:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    gpu = f", GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ""
    return f"{cpu_name()} ({cores} cores, {torch.get_num_threads()} torch threads){gpu}"


def provenance_line(command: str) -> str:
    """The closing line of a generated doc: the command, the hardware, torch's version and the time (UTC)."""
    from datetime import datetime, timezone

    when = datetime.now(timezone.utc).isoformat(timespec="seconds")
    return f"Command: `{command}`; {describe_hardware()}; torch {torch.__version__}; {when}."

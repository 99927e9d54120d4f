#!/bin/sh
# Container entrypoint: size the thread pools to the CPU quota of this container, then exec the command.
#
# A pod limited to 2 CPUs on a 64-core node still sees 64 cores; torch (OpenMP, MKL) would start 64
# threads and be throttled (pytorch/serve #1138). The quota is cgroup v2 `cpu.max` ("max 100000" or
# "200000 100000"), else cgroup v1 `cpu.cfs_quota_us` / `cpu.cfs_period_us`; rounded down, at least 1,
# at most the CPUs this process may run on. Variables already set (ADEN_THREADS, OMP_NUM_THREADS, ...) win.
set -eu

cgroup_root="${ADEN_CGROUP_ROOT:-/sys/fs/cgroup}"
cpus="$(nproc 2>/dev/null || echo 1)"
quota=""
if [ -r "$cgroup_root/cpu.max" ]; then
    read -r q p < "$cgroup_root/cpu.max" || true
    if [ "${q:-max}" != "max" ] && [ "${p:-0}" -gt 0 ]; then quota=$((q / p)); fi
elif [ -r "$cgroup_root/cpu/cpu.cfs_quota_us" ] && [ -r "$cgroup_root/cpu/cpu.cfs_period_us" ]; then
    q="$(cat "$cgroup_root/cpu/cpu.cfs_quota_us")"
    p="$(cat "$cgroup_root/cpu/cpu.cfs_period_us")"
    if [ "$q" -gt 0 ] && [ "$p" -gt 0 ]; then quota=$((q / p)); fi
fi
if [ -n "$quota" ]; then
    [ "$quota" -lt 1 ] && quota=1
    [ "$quota" -lt "$cpus" ] && cpus="$quota"
fi

export ADEN_THREADS="${ADEN_THREADS:-$cpus}"
export ADEN_PREPROCESS_WORKERS="${ADEN_PREPROCESS_WORKERS:-$cpus}"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-$cpus}"
export MKL_NUM_THREADS="${MKL_NUM_THREADS:-$cpus}"
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-$cpus}"
exec "$@"

"""Render jobs in worker processes, with a progress bar: what `aden render` and `aden render-ood` share.

Workers are spawned, never forked: an EGL context must not be inherited through fork. With one worker the jobs run
in this process, after the same initializer.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import sys
from collections.abc import Callable, Sequence
from typing import Any


def cpu_seconds() -> float:
    """This process's CPU time and its joined children's."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def run_jobs(
    jobs: Sequence[Any],
    run: Callable[[Any], Any],
    workers: int,
    initializer: Callable[..., None],
    initargs: tuple,
    chunksize: int = 1,
    progress_label: str | None = None,
) -> list[Any]:
    """`run(job)` for every job (in completion order with several workers), each worker set up by
    `initializer(*initargs)`; a tqdm bar labelled `progress_label` on stderr unless it is None."""
    progress = None
    if progress_label is not None:
        from tqdm.auto import tqdm

        progress = tqdm(total=len(jobs), unit="seq", desc=progress_label, file=sys.stderr)
    pool = None
    if workers == 1:
        initializer(*initargs)
        iterator = map(run, jobs)
    else:
        pool = mp.get_context("spawn").Pool(workers, initializer=initializer, initargs=initargs)
        iterator = pool.imap_unordered(run, jobs, chunksize=chunksize)
    results = []
    try:
        for result in iterator:
            results.append(result)
            if progress is not None:
                progress.update()
    finally:
        if pool is not None:
            pool.close()
            pool.join()
        if progress is not None:
            progress.close()
    return results

"""The model's thread: the one thread of the server whose torch ops use several cores.

GNU OpenMP (torch's intra-op pool on Linux) keeps a team of helper threads for every thread that has run a
parallel op, for as long as that thread lives. Once the teams' threads outnumber the cores, it stops letting
idle helpers spin between ops (its throttled spin count), so each of the model's hundreds of small ops waits for
its helpers to wake up. A team left behind by the thread that loaded the model is enough: a 3-image model call
on the model thread then costs what it costs on a thread alone plus 5-10 % here (AMD EPYC, fp32) and about twice
as much on an AMX machine in bf16 (issue 20). So the model is loaded, warmed up and run on this one thread;
decode threads run their torch ops single-threaded (service/decode_threads.py) and so start no team of their own.
`aden bench --served-call` measures the served call against a bare one (docs/performance.md).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

THREAD_NAME = "aden-model"


def model_thread(name: str = THREAD_NAME) -> ThreadPoolExecutor:
    """A single-thread executor: load, warm-up and every batch go through it, in that order. The batcher's other
    lanes (service/batcher.py) are threads like it that only ever run one-thread (narrow) calls."""
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix=name)

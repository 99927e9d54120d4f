"""The preprocessing pool's threads: low priority, and torch ops that stay on their own thread.

Decoding runs beside the model on the same cores. Each decode thread is made nice (the model's
intra-op threads keep their cores; docs/performance.md, contention) and its torch ops (the crop's
resize) single-threaded: from a thread of its own, a torch op would start a team of OpenMP threads of
its own beside the model's, and those wait for cores the model holds (the stalls the normalisation hit).
"""

from __future__ import annotations

import logging

import torch
from threadpoolctl import threadpool_limits

from model.hardware import lower_thread_priority


def single_threaded_torch_here() -> None:
    """Torch ops called from this thread run on it alone; every other thread keeps its thread count.

    OpenMP keeps the team size per calling thread (omp_set_num_threads, set here through threadpoolctl).
    torch sets it on a thread's first parallel op from torch.set_num_threads' value, so that runs first.
    """
    torch.get_num_threads()
    threadpool_limits(1, user_api="openmp")


def init_decode_thread(nice: int) -> None:
    """The pool's initializer: never raises (a pool whose initializer fails refuses every task)."""
    lower_thread_priority(nice)
    try:
        single_threaded_torch_here()
    except Exception as error:  # noqa: BLE001 - decoding still works, only slower beside the model
        logging.getLogger("aden.decode").warning("cannot make this thread's torch ops single-threaded: %s", error)

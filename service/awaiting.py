"""Awaiting with a time limit without losing a cancel.

On Python 3.10 and 3.11, `asyncio.wait_for` swallows a cancel of its caller that arrives in the same loop pass as
the awaited future completing: it returns the result instead of raising CancelledError (fixed in 3.12, where
wait_for is built on asyncio.timeout). A client that disconnected just as its photos finished decoding then had its
request computed anyway (tests/service/test_overload_and_deadlines.py reproduces it). `within` keeps the cancel.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable
from typing import TypeVar

T = TypeVar("T")


async def within(awaitable: Awaitable[T], timeout: float | None) -> T:
    """The result of `awaitable`, or asyncio.TimeoutError after `timeout` seconds (None: no limit). A timeout or a
    cancel of the caller cancels `awaitable` too; the caller's cancel is always raised, never turned into a result."""
    future = asyncio.ensure_future(awaitable)
    try:
        done, _ = await asyncio.wait({future}, timeout=timeout)
    except BaseException:  # the caller was cancelled: asyncio.wait leaves the future running
        future.cancel()
        raise
    if not done:
        future.cancel()
        raise asyncio.TimeoutError
    return future.result()

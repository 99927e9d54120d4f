"""`within`: a time limit that never loses the caller's cancel (asyncio.wait_for of Python < 3.12 did)."""

import asyncio

import pytest

from service.awaiting import within


def test_a_result_in_time_a_timeout_cancels_and_a_cancel_is_raised_even_as_the_result_lands():
    async def scenario():
        assert await within(asyncio.sleep(0, result=7), 5) == 7
        slow = asyncio.get_running_loop().create_future()
        with pytest.raises(asyncio.TimeoutError):
            await within(slow, 0)
        assert slow.cancelled()
        # The awaited future completes and the caller is cancelled in the same loop pass.
        for passes in range(4):
            inner = asyncio.get_running_loop().create_future()
            task = asyncio.ensure_future(within(inner, 60))
            for _ in range(passes):
                await asyncio.sleep(0)
            inner.set_result("answer")
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task

    asyncio.run(scenario())

"""The host clock the daemon stamps frames with and times its pages by.

A live run reads the host's monotonic clock (:data:`MONOTONIC`); a test rig gives the daemon
a :class:`HostClock` of its own, moved forward with each frame it delivers.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol


class HostClock(Protocol):
    """Now and a sleep, on one clock. A test rig's moves with the frames it delivers, so
    that a page's watchdog, its windows and a frame's latency follow the frames and not how
    busy the machine is. What bounds a wait for something that may never come (a robot
    call, a first frame, the health beat) stays on the wall clock: a clock that only frames
    move would never end that wait."""

    def now_us(self) -> int:
        """Now, integer microseconds (monotonic)."""
        ...

    async def sleep(self, seconds: float) -> None:
        """Return once ``seconds`` have passed on this clock."""
        ...


class MonotonicClock:
    """The host's monotonic clock: the live daemon's."""

    def now_us(self) -> int:
        """``time.monotonic`` in integer microseconds."""
        return time.monotonic_ns() // 1000

    async def sleep(self, seconds: float) -> None:
        """``asyncio.sleep``."""
        await asyncio.sleep(seconds)


MONOTONIC = MonotonicClock()


async def wait_within(host: HostClock, event: asyncio.Event, seconds: float) -> bool:
    """Wait until ``event`` is set, for at most ``seconds`` on ``host``; whether it was."""
    async with asyncio.TaskGroup() as group:
        racing = (group.create_task(event.wait()), group.create_task(host.sleep(seconds)))
        for task in racing:
            # The first to finish cancels the other (a no-op on a task already done).
            task.add_done_callback(lambda _: [other.cancel() for other in racing])
    return event.is_set()

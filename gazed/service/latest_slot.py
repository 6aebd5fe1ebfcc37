"""The one slot between capture and inference: the newest frame wins, stale ones are counted.

Latency never grows with load: a frame that was not taken before the next one arrived is
dropped (``skipped``), never queued.
"""

from __future__ import annotations

import asyncio
from typing import Generic, TypeVar

T = TypeVar("T")


class LatestSlot(Generic[T]):
    """Holds at most one item; :meth:`put` replaces, :meth:`take` waits for one."""

    def __init__(self) -> None:
        self._item: T | None = None
        self._ready = asyncio.Event()
        self.skipped = 0
        """Items replaced before anyone took them."""

    def put(self, item: T) -> None:
        """Offer the newest item, dropping an untaken older one."""
        if self._item is not None:
            self.skipped += 1
        self._item = item
        self._ready.set()

    async def take(self, timeout_s: float | None = None) -> T | None:
        """The newest item, waiting for one; None when ``timeout_s`` passes first."""
        if self._item is None:
            # asyncio.timeout, not wait_for: on 3.11 wait_for can swallow a cancellation
            # that meets the event being set, and the stage would never stop.
            try:
                async with asyncio.timeout(timeout_s):
                    await self._ready.wait()
            except TimeoutError:
                return None
        item, self._item = self._item, None
        self._ready.clear()
        return item

"""What the mock robot was asked: every call as one JSON line, the latest kept in memory for
tests and the simulated participant (``gazed mock-robot --log``; docs/pepper.md, 6)."""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, TextIO

KEPT_CALLS = 10_000
"""How many of the latest calls a :class:`CallLog` keeps in memory (about 17 minutes of
camera reads at 10 fps): a soak that runs for hours must not hold every call."""


class CallLog:
    """Every call as one JSON line to a file; the latest ``kept`` also in memory, for tests
    and the simulated participant, and a count of all."""

    def __init__(
        self,
        out: TextIO | None = None,
        listener: Callable[[dict[str, Any]], None] | None = None,
        kept: int = KEPT_CALLS,
    ) -> None:
        self._out = out
        self._listener = listener
        self._lock = threading.Lock()
        self._calls: deque[dict[str, Any]] = deque(maxlen=kept)
        self.total = 0
        """How many calls were made, also those no longer kept."""

    @property
    def calls(self) -> list[dict[str, Any]]:
        """The calls kept, oldest first (a copy: qi's threads go on calling)."""
        with self._lock:
            return list(self._calls)

    def since(self, seen: int) -> tuple[list[dict[str, Any]], int]:
        """The calls after the first ``seen`` that are still kept, and :attr:`total`: what
        to pass next time to get only the calls made meanwhile."""
        with self._lock:
            first_kept = self.total - len(self._calls)
            return list(itertools.islice(self._calls, max(seen - first_kept, 0), None)), self.total

    def __call__(self, service: str, method: str, *args: Any) -> None:
        # "t" is on the camera's clock (frames are stamped with time.time() too).
        entry = {"t": time.time(), "service": service, "method": method, "args": list(args)}
        with self._lock:
            self._calls.append(entry)
            self.total += 1
            if self._out is not None:
                self._out.write(json.dumps(entry) + "\n")
                self._out.flush()
        if self._listener is not None:  # e.g. a simulated participant who sees the tablet
            self._listener(entry)

    def named(self, method: str) -> list[dict[str, Any]]:
        """The kept calls of one method, in order."""
        with self._lock:
            return [c for c in self._calls if c["method"] == method]

"""A clock the test moves by hand, for the paces and rates kept on an injected monotonic
clock: no assert then depends on how fast the machine runs."""

from __future__ import annotations


class HandClock:
    """Reads ``now`` (seconds), which only the test changes."""

    def __init__(self, now: float = 0.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now

"""The page watchdog's arithmetic (algorithm.md, 7): which frames count, and when time is up."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class PageWatchdog:
    """The timing of one shown page, in integer microseconds on the frame clock.

    ``timeout_us`` is None where the page has no timeout (``button`` mode).
    """

    t0_us: int
    """When the page was shown."""
    timeout_us: int | None
    """How long the page may stay without a gaze completion."""

    @property
    def deadline_us(self) -> int | None:
        """The moment of a timeout advance, ``t0 + timeout``."""
        return None if self.timeout_us is None else self.t0_us + self.timeout_us

    def accepts(self, t_us: int) -> bool:
        """Whether a frame captured at ``t_us`` counts for the page: ``t0 <= t < deadline``.

        Ties go to the watchdog: a frame captured at the deadline never counts.
        """
        deadline = self.deadline_us
        return self.t0_us <= t_us and (deadline is None or t_us < deadline)

    def expired(self, t_us: int) -> bool:
        """Whether the deadline has been reached at ``t_us`` (inclusive)."""
        deadline = self.deadline_us
        return deadline is not None and t_us >= deadline

    def grace_over(self, t_us: int, grace_us: int) -> bool:
        """Live runs (``scenario.watchdog_grace_s``): whether the grace for frames captured
        before the deadline is spent at ``t_us`` (frame clock); after it, the timeout is
        taken at the deadline. A replay has every frame at hand and needs no grace."""
        deadline = self.deadline_us
        return deadline is not None and t_us >= deadline + grace_us

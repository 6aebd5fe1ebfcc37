"""The host clock expressed on the frame clock (algorithm.md, 1).

The daemon's own moments are put on capture time by an offset kept from the frames, its
minimum over the last seconds (:class:`FrameClock`): the least delayed frame is the best
estimate of the clock offset. :class:`ClockSteps` keeps a source whose own clock steps
continuous (algorithm.md, 13); :class:`CaptureTimes` does both for each frame.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


class FrameClock:
    """Sliding-window minimum of ``host - capture`` over the last ``horizon_us``."""

    __slots__ = ("_horizon_us", "_window")

    def __init__(self, horizon_us: int) -> None:
        if horizon_us <= 0:
            raise ValueError(f"clock horizon must be > 0 us, got {horizon_us}")
        self._horizon_us = horizon_us
        # (host time, offset) with increasing offsets: the front is the window's minimum.
        self._window: deque[tuple[int, int]] = deque()

    def observe(self, host_us: int, capture_us: int) -> None:
        """Record a frame captured at ``capture_us`` and received at ``host_us``."""
        offset = host_us - capture_us
        window = self._window
        while window and window[-1][1] >= offset:
            window.pop()
        window.append((host_us, offset))
        while window[0][0] <= host_us - self._horizon_us:
            window.popleft()

    @property
    def horizon_us(self) -> int:
        """How far back the minimum reaches."""
        return self._horizon_us

    @property
    def offset_us(self) -> int | None:
        """The current offset, None before the first frame."""
        return self._window[0][1] if self._window else None

    def to_frame_time(self, host_us: int) -> int:
        """A host moment on the frame clock (with the last known offset if frames stopped)."""
        t_us = self.frame_time_or_none(host_us)
        if t_us is None:
            raise RuntimeError("no frame seen yet: the frame clock is unknown")
        return t_us

    def frame_time_or_none(self, host_us: int) -> int | None:
        """:meth:`to_frame_time`, or None before the first frame."""
        offset = self.offset_us
        return None if offset is None else host_us - offset


class ClockSteps:
    """Finds steps in the frame source's clock (a robot's NTP correcting its time) and
    takes them out, so the core's clock stays continuous.

    A frame whose offset (host - capture) differs from the clock's by more than
    ``threshold_us`` is held back. A late frame after a WiFi stall looks the same, but it
    is alone: a step is confirmed once ``confirm`` frames in a row agree on it within
    ``tolerance_us``. From then on every capture time is corrected by the step.

    The step is measured as the clock measures its offset, by minimum transport delay: the
    minimum offset after the step minus the clock's offset (the minimum before it). At
    confirmation the minimum after is that of the frames held back; for one clock horizon
    after the step each frame whose offset is lower lowers the step to match, so that both
    minima are over windows of the same length. A median (or a minimum over fewer frames
    than the clock's) overestimates every step by the typical delay, and the error adds up
    step after step (algorithm.md, 13).
    """

    __slots__ = (
        "_before_us",
        "_confirm",
        "_pending",
        "_settle_until_us",
        "_threshold_us",
        "_tolerance_us",
        "correction_us",
        "steps",
    )

    def __init__(
        self, threshold_us: int = 2_000_000, confirm: int = 5, tolerance_us: int = 200_000
    ) -> None:
        self._threshold_us = threshold_us
        self._confirm = confirm
        self._tolerance_us = tolerance_us
        self._pending: list[tuple[int, int]] = []
        """(host time, shift) of each frame held back, oldest first."""
        self._before_us = 0
        """The clock's offset when the latest step was seen: the minimum before it."""
        self._settle_until_us: int | None = None
        """Until when (host time) the latest step's estimate is still refined; None: not."""
        self.correction_us = 0
        """Added to every capture time (the sum of the steps so far)."""
        self.steps = 0
        """How many steps were confirmed."""

    def correct(self, clock: FrameClock, host_us: int, capture_us: int) -> int | None:
        """The capture time on the continuous clock, or None while a step is unconfirmed
        (the frame is held back); a confirmed step changes :attr:`correction_us`, and so
        may a frame of the clock horizon after it (the step's estimate refined)."""
        t_us = capture_us + self.correction_us
        expected = clock.offset_us
        if expected is None:
            return t_us
        shift = (host_us - t_us) - expected
        if abs(shift) <= self._threshold_us:
            self._pending.clear()
            return self._refined(host_us, t_us)
        self._pending.append((host_us, shift))
        if len(self._pending) < self._confirm:
            return None
        shifts = [s for _, s in self._pending]
        if max(shifts) - min(shifts) > 2 * self._tolerance_us:
            self._pending = self._pending[1:]  # not one step: keep looking
            return None
        step = min(shifts)  # the least delayed frame after the step, as the clock's offset
        self._before_us = expected
        self._settle_until_us = self._pending[0][0] + clock.horizon_us
        self._pending.clear()
        self.correction_us += step
        self.steps += 1
        return t_us + step

    def _refined(self, host_us: int, t_us: int) -> int:
        """``t_us``, lowered while the latest step is refined when this frame's offset is
        under the minimum before the step (its estimate was too large by that much)."""
        until = self._settle_until_us
        if until is None or host_us >= until:
            self._settle_until_us = None
            return t_us
        below = self._before_us - (host_us - t_us)
        # More than the tolerance a step's frames agree within is not transport jitter.
        if below <= 0 or below > 2 * self._tolerance_us:
            return t_us
        self.correction_us -= below
        return t_us - below


@dataclass(frozen=True, slots=True)
class Stamp:
    """What :meth:`CaptureTimes.stamp` says about one frame."""

    t_us: int | None
    """The capture time on the frame clock; None: held back (a step not yet confirmed)."""
    step_us: int
    """The step in the source's clock this frame confirmed, 0 for none."""


class CaptureTimes:
    """Puts every frame's capture time on the frame clock and feeds the clock with it; with
    ``steps``, a source whose own clock can step (a robot's NTP) stays continuous."""

    __slots__ = ("_steps", "clock", "held_back")

    def __init__(self, clock: FrameClock, steps: ClockSteps | None = None) -> None:
        self.clock = clock
        self._steps = steps
        self.held_back = 0
        """Frames held back while a possible step was unconfirmed."""

    @property
    def correction_us(self) -> int:
        """Added to every capture time (the sum of the steps so far)."""
        return 0 if self._steps is None else self._steps.correction_us

    def stamp(self, host_us: int, capture_us: int) -> Stamp:
        """The frame captured at ``capture_us`` on its source's clock, received at
        ``host_us``: its time on the frame clock, which it then counts in."""
        steps = self._steps
        if steps is None:
            t_us: int | None = capture_us
            step_us = 0
        else:
            before_us, confirmed = steps.correction_us, steps.steps
            t_us = steps.correct(self.clock, host_us, capture_us)
            # A step's later refinements are not steps of their own.
            step_us = steps.correction_us - before_us if steps.steps != confirmed else 0
        if t_us is None:
            self.held_back += 1
            return Stamp(None, 0)
        self.clock.observe(host_us, t_us)
        return Stamp(t_us, step_us)

"""The host clock expressed on the frame clock (algorithm.md, 1).

The daemon's own moments (a page shown, a timer) are converted to capture time with an
offset kept from the frames: host receive time minus capture time, its minimum over the
last seconds. The minimum is the least delayed frame, the best estimate of the clock offset.
"""

from __future__ import annotations

from collections import deque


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
    def offset_us(self) -> int | None:
        """The current offset, None before the first frame."""
        return self._window[0][1] if self._window else None

    def to_frame_time(self, host_us: int) -> int:
        """A host moment on the frame clock (with the last known offset if frames stopped)."""
        offset = self.offset_us
        if offset is None:
            raise RuntimeError("no frame seen yet: the frame clock is unknown")
        return host_us - offset

"""The moving average over the last N gaze samples (algorithm.md, 3)."""

from __future__ import annotations

from collections import deque


class GazeSmoother:
    """Averages yaw and pitch over the last ``window`` samples that have a gaze.

    Fewer samples are averaged while the buffer fills; the buffer is cleared when the time
    since the previous gaze sample exceeds ``max_gap_us``, before the new sample enters it.
    Frames without gaze never reach it. It is not reset when a page is shown.
    """

    __slots__ = ("_buffer", "_last_t_us", "_max_gap_us", "window")

    def __init__(self, window: int, max_gap_us: int) -> None:
        if window < 1:
            raise ValueError(f"smoothing window must be >= 1, got {window}")
        if max_gap_us <= 0:
            raise ValueError(f"smoothing gap must be > 0 us, got {max_gap_us}")
        self.window = window
        self._max_gap_us = max_gap_us
        self._buffer: deque[tuple[float, float]] = deque(maxlen=window)
        self._last_t_us: int | None = None

    def __call__(self, t_us: int, yaw: float, pitch: float) -> tuple[float, float]:
        """Add one gaze sample and return the smoothed (yaw, pitch), in the input's units."""
        if self._last_t_us is not None and t_us - self._last_t_us > self._max_gap_us:
            self._buffer.clear()
        self._last_t_us = t_us
        buffer = self._buffer
        buffer.append((yaw, pitch))
        if len(buffer) == 1:
            return yaw, pitch
        n = len(buffer)
        # Summed afresh each time (N is small) so no rounding error accumulates over a session.
        return sum(s[0] for s in buffer) / n, sum(s[1] for s in buffer) / n

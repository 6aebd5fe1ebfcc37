"""``gazed detect``'s calibration check: which frames an ``anchors`` line makes anchors.

:class:`CheckWindows` keeps the intervals of the ``anchors`` lines since the last page line
and the frames with gaze on no page that came before their line, so that a line sent
before or after its frames gives the calibrator the same anchors (docs/detect.md).
"""

from __future__ import annotations

from bisect import bisect_right
from collections import deque
from typing import Final

from gazed.core.adaptive import AnchorKind
from gazed.core.geometry import Vec3
from gazed.errors import RequestError

MAX_HELD_FRAMES: Final = 4096
"""The frames with gaze on no page kept for an ``anchors`` line still to come, the most
recent: two minutes at 30 Hz (a check's frames older than that, sent before its line, are
no anchors). The calibrator keeps as many frames until a page show sorts them."""

HeldFrame = tuple[int, float, float, Vec3 | None]
"""A frame as the calibrator takes an anchor: capture time, raw yaw, raw pitch, eye."""


class CheckWindows:
    """The calibration check's intervals until the next page line, and the frames held
    for them. Times are the frame clock's microseconds; intervals are ``[start, end)``."""

    __slots__ = ("_ends", "_held", "_kinds", "_starts")

    def __init__(self) -> None:
        self._starts: list[int] = []
        self._ends: list[int] = []
        self._kinds: list[AnchorKind] = []
        self._held: deque[HeldFrame] = deque(maxlen=MAX_HELD_FRAMES)

    def check(self, start_us: int, end_us: int) -> int:
        """Where ``[start_us, end_us)`` goes among the intervals; :class:`RequestError` when
        it overlaps one (a frame would be two anchors)."""
        at = bisect_right(self._starts, start_us)
        for i in (at - 1, at):
            if 0 <= i < len(self._starts):
                other_start, other_end = self._starts[i], self._ends[i]
                if start_us < other_end and other_start < end_us:
                    raise RequestError(
                        f"anchors [{start_us}, {end_us}) overlaps the {self._kinds[i]} "
                        f"anchors [{other_start}, {other_end}) sent since the last page: a "
                        "frame is an anchor of one target at most"
                    )
        return at

    def add(self, at: int, kind: AnchorKind, start_us: int, end_us: int) -> list[HeldFrame]:
        """Keep the interval (at ``at``, from :meth:`check`); the held frames captured in
        it, in capture order, are its anchors so far. An empty interval holds no frame and
        is not kept."""
        if end_us == start_us:
            return []
        self._starts.insert(at, start_us)
        self._ends.insert(at, end_us)
        self._kinds.insert(at, kind)
        return [f for f in self._held if start_us <= f[0] < end_us]

    def target(self, t_us: int) -> AnchorKind | None:
        """The target of the interval a frame captured at ``t_us`` falls in, if any."""
        i = bisect_right(self._starts, t_us) - 1
        if i >= 0 and t_us < self._ends[i]:
            return self._kinds[i]
        return None

    def hold(self, frame: HeldFrame) -> None:
        """A frame with gaze on no page, outside every interval so far."""
        self._held.append(frame)

    def clear(self) -> None:
        """A page line: the intervals and frames so far are done with."""
        self._starts.clear()
        self._ends.clear()
        self._kinds.clear()
        self._held.clear()

"""The paper's threshold state detector over time-based windows (algorithm.md, 6)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import StrEnum

from gazed.core.aoi import Aoi


class State(StrEnum):
    """The reader's state on the current page."""

    IDLE = "idle"
    ENGAGED = "engaged"
    DISENGAGED = "disengaged"


@dataclass(frozen=True, slots=True)
class DetectorParams:
    """The detector's parameters, durations in integer microseconds."""

    w_e_us: int
    """Engagement confirmation window W_e."""
    w_d_us: int
    """Disengagement confirmation window W_d."""
    tau_e: float
    """Engagement threshold: the tablet share over W_e must exceed it."""
    tau_d: float
    """Disengagement threshold: the face share over W_d must exceed it."""
    min_samples: int = 2
    """The fewest samples a window must hold for a decision."""
    count_missing: bool = False
    """Whether frames without gaze are samples (in the denominator, matching no AOI)."""

    def __post_init__(self) -> None:
        if self.w_e_us <= 0 or self.w_d_us <= 0:
            raise ValueError("detector windows must be > 0")
        if not (0.0 <= self.tau_e <= 1.0 and 0.0 <= self.tau_d <= 1.0):
            raise ValueError("detector thresholds must be in [0, 1]")
        if self.min_samples < 1:
            raise ValueError("detector.min_samples must be >= 1")


@dataclass(frozen=True, slots=True)
class Transition:
    """A change of state, at the capture time of the sample that caused it."""

    t_us: int
    from_state: State
    to_state: State


@dataclass(frozen=True, slots=True)
class Evidence:
    """What the detector's next decision rests on: the share of ``target`` samples in the
    window of the current state, against its threshold (``tau_e`` while idle, ``tau_d``
    while engaged)."""

    target: Aoi
    share: float | None
    """None while the window holds no sample."""
    threshold: float


class _Window:
    """The samples of the last ``length_us`` microseconds with a running count of one AOI."""

    __slots__ = ("hits", "length_us", "samples", "target")

    def __init__(self, length_us: int, target: Aoi) -> None:
        self.length_us = length_us
        self.target = target
        self.samples: deque[tuple[int, Aoi]] = deque()
        self.hits = 0

    def push(self, t_us: int, aoi: Aoi) -> None:
        samples = self.samples
        samples.append((t_us, aoi))
        if aoi is self.target:
            self.hits += 1
        # The window is t - W < t_j <= t: a sample exactly W old has left it.
        oldest_kept = t_us - self.length_us
        while samples[0][0] <= oldest_kept:
            if samples.popleft()[1] is self.target:
                self.hits -= 1

    def clear(self) -> None:
        self.samples.clear()
        self.hits = 0


class StateDetector:
    """Idle -> engaged -> disengaged on one page; reset when a page is shown.

    Feed it the page's frames in input order; it keeps no clock of its own.
    """

    __slots__ = ("_disengage", "_engage", "_t0_us", "params", "state")

    def __init__(self, params: DetectorParams) -> None:
        self.params = params
        self._engage = _Window(params.w_e_us, Aoi.TABLET)
        self._disengage = _Window(params.w_d_us, Aoi.FACE)
        self._t0_us: int | None = None
        self.state = State.IDLE

    def reset(self, t0_us: int) -> None:
        """Start a page shown at ``t0_us``: idle, with empty windows."""
        self._t0_us = t0_us
        self._engage.clear()
        self._disengage.clear()
        self.state = State.IDLE

    def is_sample(self, aoi: Aoi) -> bool:
        """Whether a frame with this label is a sample (frames without gaze are, only with
        ``count_missing``)."""
        return aoi is not Aoi.NONE or self.params.count_missing

    def evidence(self) -> Evidence | None:
        """The share the next decision compares with its threshold; None once disengaged
        (the page has no decision left)."""
        if self.state is State.DISENGAGED:
            return None
        window, tau, _ = self._deciding()
        total = len(window.samples)
        return Evidence(window.target, window.hits / total if total else None, tau)

    def _deciding(self) -> tuple[_Window, float, State]:
        """The window the current state decides on, its threshold and the state it leads to."""
        if self.state is State.IDLE:
            return self._engage, self.params.tau_e, State.ENGAGED
        return self._disengage, self.params.tau_d, State.DISENGAGED

    def __call__(self, t_us: int, aoi: Aoi) -> Transition | None:
        """Process one frame of the page; return the transition it caused, if any."""
        t0 = self._t0_us
        if t0 is None:
            raise RuntimeError("StateDetector.reset(t0) must be called when the page is shown")
        if self.state is State.DISENGAGED or not self.is_sample(aoi):
            return None
        self._engage.push(t_us, aoi)
        self._disengage.push(t_us, aoi)
        window, tau, target = self._deciding()
        total = len(window.samples)
        if t_us - t0 < window.length_us or total < self.params.min_samples:
            return None
        if window.hits / total > tau:
            previous, self.state = self.state, target
            return Transition(t_us, previous, target)
        return None

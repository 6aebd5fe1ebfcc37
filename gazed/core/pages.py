"""The page sequence (algorithm.md, 6-8): show, count the page's samples, advance exactly once.

Pure: the caller says when a page is shown, feeds labelled frames in input order, and fires
the timeout; the sequence decides what each frame means for the current page.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

from gazed.core.aoi import Aoi
from gazed.core.detector import Evidence, State, StateDetector
from gazed.core.watchdog import PageWatchdog


class Mode(StrEnum):
    """How pages advance: by gaze (with a timeout), or by the tablet button (shadow detector)."""

    GAZE = "gaze"
    BUTTON = "button"


class Reason(StrEnum):
    """Why a page advanced."""

    GAZE = "gaze"
    TIMEOUT = "timeout"
    BUTTON = "button"


@dataclass(frozen=True, slots=True)
class PageShown:
    """Page ``page`` (1-based) was shown at ``t_us``."""

    t_us: int
    page: int


@dataclass(frozen=True, slots=True)
class StateChanged:
    """The detector changed state on ``page`` at the capture time ``t_us`` of a sample."""

    t_us: int
    page: int
    from_state: State
    to_state: State


@dataclass(frozen=True, slots=True)
class PageAdvanced:
    """Page ``page`` ended at ``t_us``, for ``reason``."""

    t_us: int
    page: int
    reason: Reason


Event = PageShown | StateChanged | PageAdvanced


class PageObserver(Protocol):
    """Told when pages come and go (the adaptive detector's calibrator)."""

    def shown(self, t_us: int) -> None:
        """A page was shown at ``t_us``."""

    def finished(self, t_us: int) -> None:
        """The shown page's reading ended at ``t_us``: its gaze completion (in ``button``
        mode the shadow detector's), or its advance if that came first."""


class PageSequence:
    """``pages`` pages shown one after another; each advances exactly once.

    ``timeouts_us`` gives each page's timeout (one value for all, or one per page); in
    ``button`` mode there is none and a gaze completion is only recorded (shadow mode).
    ``observer`` hears of every show and advance.
    """

    __slots__ = ("_detector", "_observer", "_timeouts_us", "mode", "page", "pages", "watchdog")

    def __init__(
        self,
        pages: int,
        detector: StateDetector,
        timeouts_us: int | Sequence[int],
        mode: Mode = Mode.GAZE,
        observer: PageObserver | None = None,
    ) -> None:
        if pages < 1:
            raise ValueError(f"a scenario needs at least one page, got {pages}")
        per_page = [timeouts_us] * pages if isinstance(timeouts_us, int) else list(timeouts_us)
        if len(per_page) != pages or any(t <= 0 for t in per_page):
            raise ValueError(f"need {pages} timeouts > 0, got {timeouts_us!r}")
        self.pages = pages
        self.mode = mode
        self._detector = detector
        self._observer = observer
        self._timeouts_us = per_page
        self.page = 0
        """The current or last page, 0 before the first is shown."""
        self.watchdog: PageWatchdog | None = None
        """The shown page's timing; None before a page is shown and between pages."""

    @property
    def active(self) -> bool:
        """Whether a page is on screen and has not advanced."""
        return self.watchdog is not None

    @property
    def finished(self) -> bool:
        """Whether the last page has advanced."""
        return self.page == self.pages and self.watchdog is None

    @property
    def state(self) -> State:
        """The detector's state on the current page."""
        return self._detector.state

    def evidence(self) -> Evidence | None:
        """The detector's evidence on the page on screen; None between pages."""
        return self._detector.evidence() if self.active else None

    def show(self, t_us: int) -> PageShown:
        """Show the next page at ``t_us``: reset the detector, arm the watchdog."""
        if self.active or self.finished:
            raise RuntimeError("the next page can only be shown after the current one advanced")
        self.page += 1
        timeout = self._timeouts_us[self.page - 1] if self.mode is Mode.GAZE else None
        self.watchdog = PageWatchdog(t_us, timeout)
        self._detector.reset(t_us)
        if self._observer is not None:
            self._observer.shown(t_us)
        return PageShown(t_us, self.page)

    def counts(self, t_us: int, aoi: Aoi) -> bool:
        """Whether a frame with this time and label would be a sample of the current page."""
        watchdog = self.watchdog
        return watchdog is not None and watchdog.accepts(t_us) and self._detector.is_sample(aoi)

    def sample(self, t_us: int, aoi: Aoi) -> list[Event]:
        """Feed one frame; returns its state change and, on a gaze completion, the advance.

        A frame that does not count for the page (between pages, at or after the deadline,
        a frame without gaze unless ``count_missing``) changes nothing.
        """
        if not self.counts(t_us, aoi):
            return []
        change = self._detector(t_us, aoi)
        if change is None:
            return []
        events: list[Event] = [StateChanged(t_us, self.page, change.from_state, change.to_state)]
        if change.to_state is State.DISENGAGED:
            if self.mode is Mode.GAZE:
                events.append(self._advance(t_us, Reason.GAZE))
            elif self._observer is not None:
                self._observer.finished(t_us)
        return events

    def timeout(self) -> PageAdvanced:
        """Advance the current page by its watchdog, at exactly its deadline."""
        watchdog = self.watchdog
        if watchdog is None or watchdog.deadline_us is None:
            raise RuntimeError("no page with a timeout is shown")
        return self._advance(watchdog.deadline_us, Reason.TIMEOUT)

    def press(self, t_us: int) -> PageAdvanced:
        """Advance the current page by the tablet button (``button`` mode, the paper's
        control condition; the live daemon calls it when the page's button is pressed)."""
        if self.mode is not Mode.BUTTON or self.watchdog is None:
            raise RuntimeError("the button advances a shown page in button mode only")
        return self._advance(t_us, Reason.BUTTON)

    def _advance(self, t_us: int, reason: Reason) -> PageAdvanced:
        self.watchdog = None
        if self._observer is not None:
            self._observer.finished(t_us)
        return PageAdvanced(t_us, self.page, reason)


class OfflineScenario:
    """A page sequence driven by frame times alone, as in a replay or a simulation.

    Page 1 is shown at ``first_show_us``; after page k advances at t_a, page k+1 is shown at
    ``t_a + gaps_us[k - 1]`` (the transition before it). :meth:`catch_up` fires every
    timeout and page show due at or before a time, so a caller calls it before each frame
    and once more at the end.
    """

    __slots__ = ("_gaps_us", "_next_show_us", "sequence")

    def __init__(self, sequence: PageSequence, gaps_us: Sequence[int], first_show_us: int) -> None:
        if len(gaps_us) != sequence.pages - 1 or any(g < 0 for g in gaps_us):
            raise ValueError(f"need {sequence.pages - 1} transitions >= 0, got {gaps_us!r}")
        self.sequence = sequence
        self._gaps_us = list(gaps_us)
        self._next_show_us = first_show_us

    def catch_up(self, t_us: int) -> list[Event]:
        """Every watchdog advance and page show due at or before ``t_us``, in order."""
        sequence = self.sequence
        events: list[Event] = []
        while True:
            watchdog = sequence.watchdog
            if watchdog is not None:
                if not watchdog.expired(t_us):
                    return events
                events.append(self._advanced(sequence.timeout()))
            elif sequence.finished or self._next_show_us > t_us:
                return events
            else:
                events.append(sequence.show(self._next_show_us))

    def sample(self, t_us: int, aoi: Aoi) -> list[Event]:
        """Feed one frame (after :meth:`catch_up` for its time)."""
        events = self.sequence.sample(t_us, aoi)
        if events and isinstance(events[-1], PageAdvanced):
            self._advanced(events[-1])
        return events

    def press(self, t_us: int) -> PageAdvanced:
        """The tablet button at ``t_us`` (``button`` mode, after :meth:`catch_up`)."""
        return self._advanced(self.sequence.press(t_us))

    def _advanced(self, event: PageAdvanced) -> PageAdvanced:
        if event.page < self.sequence.pages:
            self._next_show_us = event.t_us + self._gaps_us[event.page - 1]
        return event

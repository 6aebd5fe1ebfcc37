"""Success and timing-aware accuracy (algorithm.md, 9), from the core's events."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from gazed.core.detector import State
from gazed.core.pages import Event, PageAdvanced, PageShown, Reason, StateChanged


@dataclass(slots=True)
class PageOutcome:
    """What happened on one shown page (times in integer microseconds)."""

    page: int
    shown_us: int
    engaged_us: int | None = None
    """When the detector reached ``engaged``."""
    completion_us: int | None = None
    """When the detector reached ``disengaged`` (a gaze completion, or its shadow)."""
    advanced_us: int | None = None
    """When the page ended; None while unfinished."""
    reason: Reason | None = None


def page_outcomes(events: Iterable[Event]) -> list[PageOutcome]:
    """One outcome per shown page, in page order."""
    outcomes: list[PageOutcome] = []
    for event in events:
        if isinstance(event, PageShown):
            outcomes.append(PageOutcome(event.page, event.t_us))
            continue
        outcome = outcomes[-1]
        if isinstance(event, StateChanged):
            if event.to_state is State.ENGAGED:
                outcome.engaged_us = event.t_us
            elif event.to_state is State.DISENGAGED:
                outcome.completion_us = event.t_us
        elif isinstance(event, PageAdvanced):
            outcome.advanced_us, outcome.reason = event.t_us, event.reason
    return outcomes


@dataclass(frozen=True, slots=True)
class Success:
    """The paper's success rate: turns that happened by gaze, over all turns."""

    turns: int
    """Advances from page k to page k+1 (P - 1 in a whole scenario)."""
    successful: int
    """Turns on which the detector reached ``disengaged``."""
    last_page: PageOutcome | None
    """The last page of the scenario when it was shown, reported apart."""

    @property
    def rate(self) -> float | None:
        """successful / turns, None without turns."""
        return self.successful / self.turns if self.turns else None


def success(outcomes: Iterable[PageOutcome], pages: int) -> Success:
    """Count turns and gaze completions; an unfinished page is not a turn."""
    turns = successful = 0
    last: PageOutcome | None = None
    for outcome in outcomes:
        if outcome.page == pages:
            last = outcome
            continue
        if outcome.advanced_us is None:
            continue
        turns += 1
        if outcome.completion_us is not None:
            successful += 1
    return Success(turns, successful, last)


@dataclass(frozen=True, slots=True)
class TimingAccuracy:
    """The paper's timing-aware accuracy against ground-truth completion times."""

    evaluated: int
    """Turns with a ground truth."""
    on_time: int
    """Gaze completions within ``[truth - early, truth + late]``."""
    mean_latency_s: float | None
    """Mean of completion minus truth over the turns with a completion."""

    @property
    def accuracy(self) -> float | None:
        """on_time / evaluated, None without ground truth."""
        return self.on_time / self.evaluated if self.evaluated else None


def timing_accuracy(
    outcomes: Iterable[PageOutcome],
    truth_us: Mapping[int, int],
    *,
    pages: int,
    early_us: int,
    late_us: int,
) -> TimingAccuracy:
    """Score each turn (an advanced page before the last) that has a ground truth (page ->
    completion time): on time when the detector's completion lies in the acceptance window
    ``[truth - early, truth + late]``, inclusive."""
    evaluated = on_time = 0
    latencies: list[int] = []
    for outcome in outcomes:
        truth = truth_us.get(outcome.page)
        if truth is None or outcome.page == pages or outcome.advanced_us is None:
            continue
        evaluated += 1
        if outcome.completion_us is None:
            continue
        latency = outcome.completion_us - truth
        latencies.append(latency)
        if -early_us <= latency <= late_us:
            on_time += 1
    mean = sum(latencies) / len(latencies) / 1e6 if latencies else None
    return TimingAccuracy(evaluated, on_time, mean)

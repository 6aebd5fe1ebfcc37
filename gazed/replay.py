"""Replay: the core run offline over a trace, exactly as algorithm.md sections 8 and 10 say.

Page 1 is shown at the first row's time; after page k advances at t_a, page k+1 is shown at
t_a plus the transition before it. A page whose show time is after the last row is not
shown; watchdog advances are emitted up to the last row's time, inclusive.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from gazed.config import Config, ConfigError
from gazed.mapper import GazeMapper
from gazed.metrics import PageOutcome, page_outcomes
from gazed.scenario import Event, OfflineScenario, PageShown, StateChanged
from gazed.timebase import to_s, to_us
from gazed.trace import AoiRow, Trace

# At equal t the output order is sample, state, advance, page (algorithm.md, 10).
_RANK = {"sample": 0, "state": 1, "advance": 2, "page": 3}


@dataclass(frozen=True, slots=True)
class ReplayResult:
    """What a replay found."""

    timeline: list[dict[str, Any]]
    """The JSON objects of ``gazed replay --json --samples``, in output order."""
    events: list[Event]
    """Page, state and advance events in the order the core produced them."""
    outcomes: list[PageOutcome]
    """One entry per shown page."""
    pages: int
    """The scenario's number of pages."""


def event_json(event: Event) -> dict[str, Any]:
    """The JSON object of one core event."""
    if isinstance(event, PageShown):
        return {"event": "page", "t": to_s(event.t_us), "page": event.page}
    if isinstance(event, StateChanged):
        return {
            "event": "state",
            "t": to_s(event.t_us),
            "page": event.page,
            "from": event.from_state.value,
            "to": event.to_state.value,
        }
    return {
        "event": "advance",
        "t": to_s(event.t_us),
        "page": event.page,
        "reason": event.reason.value,
    }


def replay_trace(
    trace: Trace,
    config: Config,
    *,
    pages: int = 7,
    transitions_us: int | Sequence[int] | None = None,
) -> ReplayResult:
    """Run the core over ``trace``.

    ``transitions_us`` is the time between an advance and the next page: one value for all
    pages (default ``scenario.transition_s``), or one per page from page 2 on (a recording).
    """
    if transitions_us is None:
        transitions_us = to_us(config.scenario.transition_s)
    gaps = [transitions_us] * (pages - 1) if isinstance(transitions_us, int) else transitions_us
    mapper = GazeMapper.from_config(config)
    if trace.kind == "angles" and mapper.needs_eye and not trace.has_eye:
        raise ConfigError(
            'geometry.eye = "face": needs eye_x,eye_y,eye_z columns in the trace; '
            'use geometry.eye = "fixed" with geometry.eye_position_m'
        )
    scenario = OfflineScenario.from_config(config, pages, gaps, trace.rows[0].t_us)
    sequence = scenario.sequence
    # (t_us, rank, order) sorts the timeline; order keeps input order within a rank.
    timeline: list[tuple[int, int, int, dict[str, Any]]] = []
    events: list[Event] = []

    def emit(batch: list[Event]) -> None:
        for event in batch:
            events.append(event)
            payload = event_json(event)
            timeline.append((event.t_us, _RANK[payload["event"]], len(timeline), payload))

    for row in trace.rows:
        t_us = row.t_us
        emit(scenario.catch_up(t_us))
        if isinstance(row, AoiRow):
            aoi, x, y = row.aoi, None, None
        else:
            sample = mapper(t_us, row.yaw_deg, row.pitch_deg, row.eye_m)
            aoi, x, y = sample.aoi, sample.x_m, sample.y_m
        page = sequence.page if sequence.counts(t_us, aoi) else None
        timeline.append(
            (
                t_us,
                0,
                len(timeline),
                {
                    "event": "sample",
                    "t": to_s(t_us),
                    "page": page,
                    "aoi": aoi.value,
                    "x": x,
                    "y": y,
                },
            )
        )
        emit(scenario.sample(t_us, aoi))
    emit(scenario.catch_up(trace.rows[-1].t_us))
    timeline.sort(key=lambda entry: entry[:3])
    return ReplayResult([entry[3] for entry in timeline], events, page_outcomes(events), pages)

"""Replay: the core run offline over a trace or a recording (algorithm.md sections 8 and 10).

A trace: page 1 is shown at the first row's time; after page k advances at t_a, page k+1 is
shown at t_a plus the transition before it. A page whose show time is after the last row
is not shown; watchdog advances are emitted up to the last row's time, inclusive.

A recording: page 1 is shown when it was shown live, each later page its recorded
transition after the replay's own advance of the page before, with the pages' recorded
timeouts, and in ``button`` mode the recorded presses. With the recorded parameters this
reproduces the live decisions exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from gazed.config import Config, ConfigError
from gazed.detector import State, StateDetector
from gazed.mapper import GazeMapper
from gazed.metrics import PageOutcome, page_outcomes
from gazed.recording import Recording
from gazed.scenario import (
    Event,
    Mode,
    OfflineScenario,
    PageAdvanced,
    PageSequence,
    PageShown,
    Reason,
    StateChanged,
)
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


def replay_recording(
    recording: Recording, config: Config, *, timeouts_us: Sequence[int] | None = None
) -> ReplayResult:
    """Run the core over a recording's frames with ``config`` (the recorded one, or with
    overrides); ``timeouts_us`` replaces the recorded per-page timeouts."""
    shown = recording.of("page")
    if not shown:
        raise ConfigError(f"{recording.folder}: no page was shown in this session")
    pages = recording.pages
    gaps = [int(r["transition_us"]) for r in shown[1:]]
    # Pages never shown live have no recorded transition: the replay stops before them.
    gaps += [_NEVER] * (pages - 1 - len(gaps))
    mode = Mode(recording.condition)
    sequence = PageSequence(
        pages,
        StateDetector(config.detector.params()),
        list(timeouts_us) if timeouts_us is not None else recording.timeouts_us,
        mode,
    )
    scenario = OfflineScenario(sequence, gaps, int(shown[0]["t_us"]))
    presses = [int(r["t_us"]) for r in recording.of("advance") if r["reason"] == "button"]
    mapper = GazeMapper.from_config(config)
    timeline: list[tuple[int, int, int, dict[str, Any]]] = []
    events: list[Event] = []

    def emit(batch: list[Event]) -> None:
        for event in batch:
            events.append(event)
            payload = event_json(event)
            timeline.append((event.t_us, _RANK[payload["event"]], len(timeline), payload))

    def press_until(t_us: int) -> None:
        while presses and presses[0] <= t_us:
            at = presses.pop(0)
            emit(scenario.catch_up(at))
            if sequence.active:
                emit([scenario.press(at)])

    frames = recording.frames()
    for frame in frames:
        t_us = frame.t_us
        press_until(t_us)
        emit(scenario.catch_up(t_us))
        sample = mapper(t_us, frame.yaw_raw, frame.pitch_raw, frame.eye_m, frame.spread_deg)
        # A late frame reached the core after its page had advanced live: it never counts.
        counts = not frame.late and sequence.counts(t_us, sample.aoi)
        timeline.append(
            (
                t_us,
                0,
                len(timeline),
                {
                    "event": "sample",
                    "t": to_s(t_us),
                    "page": sequence.page if counts else None,
                    "aoi": sample.aoi.value,
                    "x": sample.x_m,
                    "y": sample.y_m,
                },
            )
        )
        if counts:
            emit(scenario.sample(t_us, sample.aoi))
    # The live run went on past its last frame (a robot away, a timeout without frames).
    end_us = recording.end_us
    press_until(end_us)
    emit(scenario.catch_up(end_us))
    timeline.sort(key=lambda entry: entry[:3])
    return ReplayResult([entry[3] for entry in timeline], events, page_outcomes(events), pages)


_NEVER = 10**15
"""A transition no replay reaches (about 30 years)."""


def live_events(recording: Recording) -> list[Event]:
    """The page, state and advance events of the live run, as the core's events."""
    events: list[Event] = []
    for r in recording.records:
        kind = r["type"]
        if kind == "page":
            events.append(PageShown(int(r["t_us"]), int(r["page"])))
        elif kind == "state":
            events.append(
                StateChanged(int(r["t_us"]), int(r["page"]), State(r["from"]), State(r["to"]))
            )
        elif kind == "advance":
            events.append(PageAdvanced(int(r["t_us"]), int(r["page"]), Reason(r["reason"])))
    return events

"""Replay: the core run offline over a trace or a recording.

A trace's pages are shown as algorithm.md sections 8 and 10 say; a recording's as they
were live (show times, transitions, timeouts, presses), so that with the recorded
parameters a replay makes the live decisions exactly (docs/recording.md, "Replaying a
recording").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from gazed.config import Config
from gazed.config.builders import calibrator, gaze_mapper, offline_scenario
from gazed.core.adaptive import AnchorKind
from gazed.core.aoi import Aoi
from gazed.core.detector import State
from gazed.core.labels import LabelledSample
from gazed.core.metrics import PageOutcome, page_outcomes
from gazed.core.pages import (
    Event,
    PageAdvanced,
    PageShown,
    Reason,
    StateChanged,
)
from gazed.core.timebase import to_s, to_us
from gazed.errors import ConfigError, RecordingError
from gazed.record.reader import RecordedFrame, Recording
from gazed.record.schema import Kind
from gazed.record.trace import AoiRow, Trace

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
    samples: list[tuple[LabelledSample, int | None]]
    """Each labelled frame (recordings and angle traces, not ``t,aoi`` traces) with the
    page it counted for."""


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


class _Timeline:
    """Events and samples as they come, sorted at the end by (t, rank, arrival)."""

    def __init__(self) -> None:
        self._entries: list[tuple[int, int, int, dict[str, Any]]] = []
        self.events: list[Event] = []
        self.samples: list[tuple[LabelledSample, int | None]] = []

    def emit(self, batch: list[Event]) -> None:
        for event in batch:
            self.events.append(event)
            payload = event_json(event)
            self._entries.append((event.t_us, _RANK[payload["event"]], len(self._entries), payload))

    def sample(
        self, t_us: int, page: int | None, aoi: Aoi, x: float | None, y: float | None
    ) -> None:
        payload = {
            "event": "sample",
            "t": to_s(t_us),
            "page": page,
            "aoi": aoi.value,
            "x": x,
            "y": y,
        }
        self._entries.append((t_us, 0, len(self._entries), payload))

    def result(self, pages: int) -> ReplayResult:
        self._entries.sort(key=lambda entry: entry[:3])
        timeline = [entry[3] for entry in self._entries]
        outcomes = page_outcomes(self.events)
        return ReplayResult(timeline, self.events, outcomes, pages, self.samples)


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
    offsets = calibrator(config)
    mapper = gaze_mapper(config, offsets)
    if trace.kind == "angles" and mapper.needs_eye and not trace.has_eye:
        raise ConfigError(
            'geometry.eye = "face": needs eye_x,eye_y,eye_z columns in the trace; '
            'use geometry.eye = "fixed" with geometry.eye_position_m'
        )
    scenario = offline_scenario(config, pages, gaps, trace.rows[0].t_us, calibrator=offsets)
    sequence = scenario.sequence
    timeline = _Timeline()
    for row in trace.rows:
        t_us = row.t_us
        timeline.emit(scenario.catch_up(t_us))
        sample = None
        if isinstance(row, AoiRow):
            aoi, x, y = row.aoi, None, None
        else:
            sample = mapper(t_us, row.yaw_deg, row.pitch_deg, row.eye_m)
            aoi, x, y = sample.aoi, sample.x_m, sample.y_m
        page = sequence.page if sequence.counts(t_us, aoi) else None
        timeline.sample(t_us, page, aoi, x, y)
        if sample is not None:
            timeline.samples.append((sample, page))
        timeline.emit(scenario.sample(t_us, aoi))
    timeline.emit(scenario.catch_up(trace.rows[-1].t_us))
    return timeline.result(pages)


def replay_recording(
    recording: Recording, config: Config, *, frames: Sequence[RecordedFrame] | None = None
) -> ReplayResult:
    """Run the core over a recording's frames with ``config`` (the recorded one, or with
    overrides). The pages keep their recorded timeouts unless ``config`` changes
    ``scenario.timeout_s``, which then applies to every page. ``frames`` replaces the
    recorded frames (analyze: a new model's angles over the session's pages and presses)."""
    first_shown_us = recording.first_shown_us
    if first_shown_us is None:
        raise RecordingError(f"{recording.folder}: no page was shown in this session")
    if frames is None:
        frames, end_us = recording.frames(), recording.end_us
    else:
        # The session's own advances are what is being redone: only its shows and presses
        # bound the end.
        shown = [int(r["t_us"]) for r in recording.of(Kind.PAGE)]
        end_us = max([f.t_us for f in frames] + shown + recording.presses_us())
    timeouts_us = recording.timeouts_us
    if config.scenario.timeout_s != recording.run_config.scenario.timeout_s:
        timeouts_us = [to_us(config.scenario.timeout_s)] * recording.pages
    offsets = calibrator(config)
    if offsets is not None:
        # What the robot said is a fact of the recording, whatever the replay decides: the
        # calibrator uses a speech only for frames captured before the page it preceded.
        for say in recording.says_us():
            offsets.say(*say)
    scenario = offline_scenario(
        config,
        recording.pages,
        recording.gaps_us(),
        first_shown_us,
        mode=recording.condition,
        timeouts_us=timeouts_us,
        calibrator=offsets,
    )
    sequence = scenario.sequence
    presses = recording.presses_us()
    mapper = gaze_mapper(config, offsets)
    for target, yaw, pitch, eye in recording.anchors():
        mapper.anchor(AnchorKind(target), yaw, pitch, eye)
    timeline = _Timeline()

    def press_until(t_us: int) -> None:
        while presses and presses[0] <= t_us:
            at = presses.pop(0)
            timeline.emit(scenario.catch_up(at))
            if sequence.active:
                timeline.emit([scenario.press(at)])

    for frame in frames:
        t_us = frame.t_us
        press_until(t_us)
        timeline.emit(scenario.catch_up(t_us))
        sample = mapper(t_us, frame.yaw_raw, frame.pitch_raw, frame.eye_m, frame.spread_deg)
        # A late frame reached the core after its page had advanced live: it never counts.
        counts = not frame.late and sequence.counts(t_us, sample.aoi)
        page = sequence.page if counts else None
        timeline.sample(t_us, page, sample.aoi, sample.x_m, sample.y_m)
        timeline.samples.append((sample, page))
        if counts:
            timeline.emit(scenario.sample(t_us, sample.aoi))
    # The live run went on past its last frame (a robot away, a timeout without frames).
    press_until(end_us)
    timeline.emit(scenario.catch_up(end_us))
    return timeline.result(recording.pages)


def live_events(recording: Recording) -> list[Event]:
    """The page, state and advance events of the live run, as the core's events."""
    events: list[Event] = []
    for r in recording.records:
        kind = r["type"]
        if kind == Kind.PAGE:
            events.append(PageShown(int(r["t_us"]), int(r["page"])))
        elif kind == Kind.STATE:
            events.append(
                StateChanged(int(r["t_us"]), int(r["page"]), State(r["from"]), State(r["to"]))
            )
        elif kind == Kind.ADVANCE:
            events.append(PageAdvanced(int(r["t_us"]), int(r["page"]), Reason(r["reason"])))
    return events

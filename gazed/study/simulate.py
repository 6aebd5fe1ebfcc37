"""Synthetic sessions: a simulated participant in closed loop with the core (``gazed simulate``).

The camera samples the participant at a frame rate with jitter, dropped frames and bursts
of face loss; every frame goes through the same core as a replay, and the pages the core
shows are the ones the participant reads. The result is a ``t,yaw,pitch`` trace of raw
model angles which, replayed with the same configuration, shows the same pages at the
same times (page 1 appears with the first frame, as in a replay).
"""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gazed.config import Config
from gazed.config.builders import gaze_mapper, offline_scenario
from gazed.core.labels import LabelledSample
from gazed.core.pages import (
    Event,
    Mode,
    OfflineScenario,
    PageAdvanced,
    PageShown,
    StateChanged,
)
from gazed.core.timebase import to_us
from gazed.errors import ConfigError
from gazed.record.annotations import write_annotations
from gazed.record.trace import AngleRow
from gazed.study.participant import Participant, Profile, Scene

if TYPE_CHECKING:
    from gazed.record.writer import Recorder

MAX_RATE_HZ = 1000.0


@dataclass(frozen=True, slots=True)
class Camera:
    """How frames are taken."""

    rate_hz: float = 10.0
    """Nominal frame rate, at most 1000 Hz."""
    jitter_ms: float = 0.0
    """Standard deviation of the capture time around the nominal one, milliseconds."""
    drop: float = 0.0
    """Probability that a frame is lost on the way (no row at all)."""
    face_loss: float = 0.0
    """Probability, per frame, that a burst without a detected face starts."""
    face_loss_s: float = 0.5
    """Length of one burst without a face, seconds."""

    def __post_init__(self) -> None:
        if not 0 < self.rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"camera rate_hz must be in (0, {MAX_RATE_HZ:g}]")
        if not (0 <= self.jitter_ms <= 1000 and 0 <= self.face_loss_s <= 60):
            raise ValueError("camera jitter_ms must be in [0, 1000] and face_loss_s in [0, 60]")
        if not (0.0 <= self.drop < 1.0 and 0.0 <= self.face_loss <= 1.0):
            raise ValueError("camera drop must be in [0, 1) and face_loss in [0, 1]")


@dataclass(frozen=True, slots=True)
class SimulatedSession:
    """A simulated session: the trace, and what the core decided while it was made."""

    rows: list[AngleRow]
    events: list[Event]
    truth_us: dict[int, int]
    """Page -> when the participant finished reading it (the ground truth)."""
    samples: list[tuple[LabelledSample, int | None]]
    """Each row as the core saw it, with the page it counted for."""


def simulate_session(
    config: Config,
    *,
    profile: Profile | None = None,
    camera: Camera | None = None,
    seed: int = 0,
    pages: int = 7,
    tail_s: float = 1.0,
    condition: str = "gaze",
    press_delay_s: float = 1.5,
) -> SimulatedSession:
    """One participant's session, run in closed loop; ends ``tail_s`` after the last page.

    In the ``button`` condition (the paper's control) there is no timeout: the participant
    finishes a page, looks back at the robot as readers do, and presses the tablet's button
    ``press_delay_s`` after finishing; the detector runs in shadow."""
    if condition not in ("gaze", "button"):
        raise ConfigError(f"condition {condition!r}: must be gaze or button")
    profile = profile or Profile()
    camera = camera or Camera()
    participant = Participant(profile, Scene.from_config(config), seed)
    mapper = gaze_mapper(config)
    if mapper.needs_eye:
        raise ConfigError(
            'geometry.eye = "face": simulate places the eyes at geometry.eye_position_m; '
            'use geometry.eye = "fixed"'
        )
    timeout_us = to_us(config.scenario.timeout_s)
    transition_us = to_us(config.scenario.transition_s)
    rng = random.Random(f"gazed-camera/{seed}")
    period_us = to_us(1.0 / camera.rate_hz)
    press_us = to_us(press_delay_s)
    button = condition == "button"
    # A safe upper bound: every page times out (button: the longest reading is drawn below
    # mean + 6 sd).
    page_us = timeout_us
    if button:
        page_us = (
            to_us(profile.reaction_s + profile.reading_s + 6 * profile.reading_sd_s) + press_us
        )
    limit_us = pages * (page_us + transition_us) + to_us(tail_s) + 2 * period_us
    end_us: int | None = None
    face_lost_until_us = -1
    rows: list[AngleRow] = []
    events: list[Event] = []
    samples: list[tuple[LabelledSample, int | None]] = []
    scenario: OfflineScenario | None = None

    def tell(batch: list[Event]) -> None:
        for event in batch:
            events.append(event)
            if isinstance(event, PageShown):
                participant.page_shown(event.page, event.t_us)
            elif isinstance(event, PageAdvanced):
                participant.page_ended()

    def catch_up(scenario: OfflineScenario, t_us: int) -> None:
        tell(scenario.catch_up(t_us))
        sequence = scenario.sequence
        # Button: every press due by now (a press at a frame's time comes before it).
        while button and sequence.active:
            press = participant.finished_us[sequence.page] + press_us
            if press > t_us:
                break
            tell([scenario.press(press)])
            tell(scenario.catch_up(t_us))

    previous_us = 0
    for frame in range(limit_us // period_us + 1):
        nominal_us = frame * period_us
        if end_us is not None and nominal_us > end_us:
            break
        t_us = max(previous_us, nominal_us + round(rng.gauss(0.0, camera.jitter_ms * 1e3)))
        lost = rng.random() < camera.drop
        if face_lost_until_us < t_us and rng.random() < camera.face_loss:
            face_lost_until_us = t_us + to_us(camera.face_loss_s)
        if lost:
            continue
        previous_us = t_us
        if scenario is None:  # page 1 appears with the first frame, as in a replay
            scenario = offline_scenario(
                config,
                pages,
                [transition_us] * (pages - 1),
                t_us,
                mode=Mode.BUTTON if button else Mode.GAZE,
            )
        catch_up(scenario, t_us)
        if t_us <= face_lost_until_us:
            row = AngleRow(t_us, None, None)
        else:
            yaw, pitch = participant.gaze(t_us)
            row = AngleRow(t_us, round(yaw, 4), round(pitch, 4))
        rows.append(row)
        # The core sees the frame exactly as a replay will read it back from the trace.
        sample = mapper(t_us, row.yaw_deg, row.pitch_deg)
        counted = scenario.sequence.page if scenario.sequence.counts(t_us, sample.aoi) else None
        samples.append((sample, counted))
        tell(scenario.sample(t_us, sample.aoi))
        if end_us is None and scenario.sequence.finished:
            end_us = t_us + to_us(tail_s)
    if scenario is not None:
        catch_up(scenario, rows[-1].t_us)
    return SimulatedSession(rows, events, dict(participant.finished_us), samples)


def write_recording(
    root: Path,
    name: str,
    config: Config,
    session: SimulatedSession,
    *,
    participant: str,
    pages: int = 7,
    condition: str = "gaze",
    timeouts_us: Sequence[int] | None = None,
    meta: Mapping[str, Any] | None = None,
    frame_fields: Sequence[Mapping[str, Any]] | None = None,
) -> Path:
    """Write a session made offline (simulated, or analysed from a video) as a recording
    (docs/recording.md), with its ground truth as ``annotations.csv``: replay, tune and
    report take it like a live one. ``frame_fields`` adds fields to each frame's record
    (spreads, face box, timings)."""
    from gazed.config import to_toml
    from gazed.record.writer import Recorder

    recorder = Recorder.create(
        root,
        name,
        config_toml=to_toml(config),
        meta={
            "session": name,
            "participant": participant,
            "condition": condition,
            "model": None,
            "provider": "simulated participant",
            "robot": None,
            **(meta or {}),
        },
    )
    timeouts = list(timeouts_us or [to_us(config.scenario.timeout_s)] * pages)
    recorder.record_start(
        config, session=name, participant=participant, condition=condition, timeouts_us=timeouts
    )
    extras = list(frame_fields) if frame_fields is not None else [{}] * len(session.rows)
    previous_us: int | None = None
    events = iter(session.events)
    pending = next(events, None)
    for row, (sample, page), extra in zip(session.rows, session.samples, extras, strict=True):
        # Events happen at or before the frame that caused them; a show, before it.
        while (
            pending is not None
            and pending.t_us <= row.t_us
            and not (isinstance(pending, StateChanged | PageAdvanced) and pending.t_us == row.t_us)
        ):
            previous_us = _record_event(recorder, pending, previous_us, timeouts, condition)
            pending = next(events, None)
        recorder.record(
            "frame",
            t_us=row.t_us,
            yaw_raw=row.yaw_deg,
            pitch_raw=row.pitch_deg,
            eye=None if row.eye_m is None else list(row.eye_m),
            **sample.fields(),
            page=page,
            late=False,
            **extra,
        )
        while (
            pending is not None
            and pending.t_us == row.t_us
            and isinstance(pending, StateChanged | PageAdvanced)
        ):
            previous_us = _record_event(recorder, pending, previous_us, timeouts, condition)
            pending = next(events, None)
    while pending is not None:
        previous_us = _record_event(recorder, pending, previous_us, timeouts, condition)
        pending = next(events, None)
    recorder.record("end", reason="finished")
    recorder.finish()
    if session.truth_us:
        write_annotations(recorder.folder / "annotations.csv", session.truth_us)
    return recorder.folder


def _record_event(
    recorder: Recorder,
    event: Event,
    previous_us: int | None,
    timeouts_us: Sequence[int],
    condition: str,
) -> int | None:
    if isinstance(event, PageShown):
        timeout = None if condition == "button" else timeouts_us[event.page - 1]
        recorder.record_event(
            event,
            transition_us=None if previous_us is None else event.t_us - previous_us,
            deadline_us=None if timeout is None else event.t_us + timeout,
        )
        return previous_us
    recorder.record_event(event)
    return event.t_us if isinstance(event, PageAdvanced) else previous_us

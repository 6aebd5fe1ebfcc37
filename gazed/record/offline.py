"""A session made offline (simulated, or analysed from a video) written as a recording.

The recording is what a live run of the same frames would have written (docs/recording.md),
with the session's ground truth as ``annotations.csv``: replay, tune and report take it
like a live one.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gazed.config import Config, to_toml
from gazed.core.geometry import Vec3
from gazed.core.labels import LabelledSample
from gazed.core.pages import Event, Mode, PageAdvanced, PageShown, StateChanged
from gazed.core.timebase import to_us
from gazed.record import schema
from gazed.record.annotations import write_annotations
from gazed.record.trace import AngleRow
from gazed.record.writer import Recorder

SIMULATED_SPEECH = "(simulated speech)"
"""The text of a speech a simulated session records: the simulation knows only its times."""


@dataclass(frozen=True, slots=True)
class CheckAnchors:
    """The calibration check a session started from: raw yaw, raw pitch and eye of each
    frame taken at the face and at the tablet."""

    face: list[tuple[float, float, Vec3 | None]] = field(default_factory=list)
    tablet: list[tuple[float, float, Vec3 | None]] = field(default_factory=list)


SIMULATED_CHECK = "simulated check"
"""The source an offline session's calibration check is recorded with."""


@dataclass(frozen=True, slots=True)
class OfflineSession:
    """A session run offline: the frames, and what the core decided on them."""

    rows: list[AngleRow]
    events: list[Event]
    truth_us: dict[int, int]
    """Page -> when the participant finished reading it (the ground truth), if known."""
    samples: list[tuple[LabelledSample, int | None]]
    """Each row as the core saw it, with the page it counted for."""
    says_us: list[tuple[int, int]] = field(default_factory=list)
    """When the robot spoke, ``[start, end)`` in order; the n-th speech precedes page n."""
    check: CheckAnchors | None = None
    """The calibration check the session started from, if any."""


def write_recording(
    root: Path,
    name: str,
    config: Config,
    session: OfflineSession,
    *,
    participant: str,
    pages: int = 7,
    condition: Mode = Mode.GAZE,
    timeouts_us: Sequence[int] | None = None,
    meta: Mapping[str, Any] | None = None,
    measured: Sequence[schema.Measured] | None = None,
) -> Path:
    """Write ``session`` as the recording ``root/name`` and return its folder; ``measured``
    is what the vision path measured in each row (analyze), none for a simulated one."""
    recorder = Recorder.create(
        root,
        name,
        config_toml=to_toml(config),
        meta={
            "session": name,
            "participant": participant,
            "condition": condition.value,
            "model": None,
            "provider": "simulated participant",
            "robot": None,
            **(meta or {}),
        },
    )
    timeouts = list(timeouts_us or [to_us(config.scenario.timeout_s)] * pages)
    recorder.write(
        schema.start(
            config,
            session=name,
            participant=participant,
            condition=condition,
            timeouts_us=timeouts,
        )
    )
    if session.check is not None:
        recorder.write(schema.anchors(SIMULATED_CHECK, session.check.face, session.check.tablet))
    events = _EventWriter(recorder, timeouts, condition, iter(session.events), session.says_us)
    seen: Sequence[schema.Measured | None] = (
        measured if measured is not None else [None] * len(session.rows)
    )
    for row, (sample, page), frame in zip(session.rows, session.samples, seen, strict=True):
        # Events happen at or before the frame that caused them; a page is shown before it.
        events.before_frame(row.t_us)
        recorder.write(
            schema.frame(
                sample,
                yaw_raw=row.yaw_deg,
                pitch_raw=row.pitch_deg,
                eye=row.eye_m,
                page=page,
                measured=frame,
            )
        )
        events.after_frame(row.t_us)
    events.rest()
    recorder.write(schema.end("finished"))
    recorder.finish()
    if session.truth_us:
        write_annotations(recorder.folder / "annotations.csv", session.truth_us)
    return recorder.folder


class _EventWriter:
    """The session's events, written in order between its frames; a page shown gets its
    transition from the advance before and its deadline. A speech is written where the
    live daemon writes it, when it has ended: after the frames captured during it, before
    the page it precedes."""

    def __init__(
        self,
        recorder: Recorder,
        timeouts_us: Sequence[int],
        condition: Mode,
        events: Iterator[Event],
        says_us: Sequence[tuple[int, int]],
    ) -> None:
        self._recorder = recorder
        self._timeouts_us = timeouts_us
        self._condition = condition
        self._events = events
        self._pending: Event | None = next(events, None)
        self._advanced_us: int | None = None
        self._says = list(says_us)
        self._said = 0
        """How many speeches are written."""

    def before_frame(self, t_us: int) -> None:
        """The speeches ended and the events up to a frame's time that it did not cause."""
        self._say_until(t_us)
        while (
            (event := self._pending) is not None
            and event.t_us <= t_us
            and not _caused_by_frame(event, t_us)
        ):
            self._write(event)

    def after_frame(self, t_us: int) -> None:
        """The state change and advance the frame at ``t_us`` caused."""
        while (event := self._pending) is not None and _caused_by_frame(event, t_us):
            self._write(event)

    def rest(self) -> None:
        """The events and speeches after the last frame."""
        while self._pending is not None:
            self._write(self._pending)
        self._say_until(None)

    def _say_until(self, t_us: int | None) -> None:
        """Write the speeches that ended at or before ``t_us`` (None: all that are left)."""
        while self._said < len(self._says):
            start_us, end_us = self._says[self._said]
            if t_us is not None and end_us > t_us:
                return
            self._said += 1
            self._recorder.write(
                schema.say(self._said, SIMULATED_SPEECH, start_us=start_us, end_us=end_us)
            )

    def _write(self, event: Event) -> None:
        if isinstance(event, PageShown):
            self._say_until(event.t_us)
            timeout_us = None
            if self._condition is Mode.GAZE:
                timeout_us = self._timeouts_us[event.page - 1]
            previous_us = self._advanced_us
            record = schema.page_shown(
                event,
                transition_us=None if previous_us is None else event.t_us - previous_us,
                deadline_us=None if timeout_us is None else event.t_us + timeout_us,
            )
        elif isinstance(event, StateChanged):
            record = schema.state(event)
        else:
            record = schema.advance(event)
            self._advanced_us = event.t_us
        self._recorder.write(record)
        self._pending = next(self._events, None)


def _caused_by_frame(event: Event, t_us: int) -> bool:
    """A state change or an advance at a frame's time is that frame's doing."""
    return isinstance(event, StateChanged | PageAdvanced) and event.t_us == t_us

"""Every event's payload (docs/events.md, "Messages"), each topic and kind built in one place.

A builder returns a frozen payload: its topic, its fields in their order on the wire, with
their units; the :class:`~gazed.service.bus.publisher.EventPublisher` stamps the envelope
(:class:`~gazed.service.bus.events.Event`). A topic with several shapes has one class per
kind, told apart by its ``event`` field; :func:`read` is the reader's side.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from gazed.core.calibration import CalibrationSummary, TargetResult
from gazed.core.detector import Evidence
from gazed.core.labels import LabelledSample
from gazed.core.pages import Mode
from gazed.core.pages import PageAdvanced as AdvancedInCore
from gazed.core.pages import StateChanged as ChangedInCore
from gazed.core.timebase import to_s
from gazed.service.bus.events import ENVELOPE, SCHEMA_VERSION, Event, Topic
from gazed.service.bus.wire import Part, read_fields, shown, specs


class TopicPayload(Part):
    """A part published on a topic: an event's payload."""

    __slots__ = ()
    topic: ClassVar[Topic]
    """The topic it is published on."""


def _kind(name: str) -> Any:
    """The ``event`` field of one kind of a topic: always ``name``, never passed in."""
    return field(default=name, init=False)


# --- session ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class SessionStarted(TopicPayload):
    """A session started (before its first frame: its ``t`` is None)."""

    topic: ClassVar[Topic] = Topic.SESSION
    event: Literal["started"] = _kind("started")
    participant: str
    condition: str
    """``gaze`` or ``button`` (how its pages advance)."""
    pages: int
    """How many pages its scenario has."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SessionEnded(TopicPayload):
    """A session ended, its recording closed."""

    topic: ClassVar[Topic] = Topic.SESSION
    event: Literal["ended"] = _kind("ended")
    reason: str
    """``finished``, ``stopped``, ``shutdown``, ``recording_failed`` or ``internal_error``."""


def session_started(participant: str, condition: Mode, pages: int) -> SessionStarted:
    """A session's start."""
    return SessionStarted(participant=participant, condition=condition.value, pages=pages)


def session_ended(reason: str) -> SessionEnded:
    """A session's end, for ``reason``."""
    return SessionEnded(reason=reason)


# --- pages, states, marks ---------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class PageShown(TopicPayload):
    """A page is on the tablet (``t``: when the robot had it)."""

    topic: ClassVar[Topic] = Topic.PAGE
    page: int
    """1-based."""
    event: Literal["shown"] = _kind("shown")
    deadline: float | None
    """When the page watchdog advances it, seconds on the frame clock; None in button mode."""


@dataclass(frozen=True, slots=True, kw_only=True)
class PageAdvanced(TopicPayload):
    """A page ended (``t``: the deciding frame's capture, the deadline, or the press)."""

    topic: ClassVar[Topic] = Topic.PAGE
    page: int
    """1-based."""
    event: Literal["advanced"] = _kind("advanced")
    reason: str
    """``gaze``, ``timeout`` or ``button``."""


@dataclass(frozen=True, slots=True, kw_only=True)
class StateChanged(TopicPayload):
    """The detector changed state (``t``: the capture time of the sample that caused it)."""

    topic: ClassVar[Topic] = Topic.STATE
    page: int
    from_state: str = field(metadata={"wire": "from"})
    """``idle``, ``engaged`` or ``disengaged`` (``from`` on the wire)."""
    to_state: str = field(metadata={"wire": "to"})
    """``idle``, ``engaged`` or ``disengaged`` (``to`` on the wire)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Mark(TopicPayload):
    """The experimenter marked that the participant finished reading ``page``."""

    topic: ClassVar[Topic] = Topic.MARK
    page: int
    after_advance: bool = field(default=False, metadata={"omitted": True})
    """A mark after the page advanced, while it was still on the tablet (on the wire only
    when true)."""
    label: str | None = field(default=None, metadata={"omitted": True})
    """The experimenter's words for the moment (on the wire only when the mark had one)."""


def page_shown(page: int, deadline_us: int | None) -> PageShown:
    """Page ``page`` shown, its watchdog's deadline in microseconds on the frame clock."""
    return PageShown(page=page, deadline=None if deadline_us is None else to_s(deadline_us))


def page_advanced(event: AdvancedInCore) -> PageAdvanced:
    """The core's advance of a page."""
    return PageAdvanced(page=event.page, reason=event.reason.value)


def state_changed(event: ChangedInCore) -> StateChanged:
    """The core's change of the detector's state."""
    return StateChanged(
        page=event.page, from_state=event.from_state.value, to_state=event.to_state.value
    )


def mark(page: int, *, after_advance: bool, label: str | None = None) -> Mark:
    """The experimenter's mark on ``page``, with its ``label`` if it had one."""
    return Mark(page=page, after_advance=after_advance, label=label)


# --- gaze -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class Window(Part):
    """What the detector's next decision rests on."""

    aoi: str
    """The area it counts: ``tablet`` while idle, ``face`` while engaged."""
    share: float | None
    """The share of that area's samples in the window; None while the window is empty."""
    threshold: float
    """``tau_e`` or ``tau_d``."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Gaze(TopicPayload):
    """One processed frame's gaze (``t``: its capture time), between sessions too."""

    topic: ClassVar[Topic] = Topic.GAZE
    yaw: float | None
    """Smoothed, after ``gaze.yaw_sign``, degrees; None without gaze."""
    pitch: float | None
    """Smoothed, after ``gaze.pitch_sign``, degrees; None without gaze."""
    x: float | None
    """The point on the robot plane, metres; None without one."""
    y: float | None
    """The point on the robot plane, metres; None without one."""
    aoi: str
    """``tablet``, ``face``, ``elsewhere``, or ``none`` without gaze."""
    spread: float | None
    """The larger of the model's two bin spreads, degrees (its confidence); None: unknown."""
    latency_ms: float
    """From the frame's capture to the decision on it, milliseconds on the frame clock."""
    window: Window | None
    """None between pages, between sessions and once disengaged."""


def gaze(
    sample: LabelledSample,
    *,
    spread_deg: float | None,
    latency_ms: float,
    evidence: Evidence | None,
) -> Gaze:
    """A frame's gaze as the core labelled it, with what the detector's window holds."""
    window = None
    if evidence is not None:
        window = Window(
            aoi=evidence.target.value, share=evidence.share, threshold=evidence.threshold
        )
    return Gaze(
        yaw=sample.yaw_deg,
        pitch=sample.pitch_deg,
        x=sample.x_m,
        y=sample.y_m,
        aoi=sample.aoi.value,
        spread=spread_deg,
        latency_ms=latency_ms,
        window=window,
    )


# --- calibration ------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class TargetHits(Part):
    """The calibration check's numbers for one target (docs/calibration.md)."""

    frames: int
    """Frames taken at the target."""
    gaze_frames: int
    """Of them, the frames with gaze."""
    hit_rate: float | None
    """The share of the gaze frames the paper's AOIs label as the target; None without any."""
    offset_deg: tuple[float, float] | None
    """The median (yaw, pitch) of the gaze minus the target's direction, degrees."""
    corrected_hit_rate: float | None
    """The hit rate of the gaze corrected by the adaptive detector's offset."""


@dataclass(frozen=True, slots=True, kw_only=True)
class CalibrationStarted(TopicPayload):
    """A calibration check started, between sessions."""

    topic: ClassVar[Topic] = Topic.CALIBRATION
    event: Literal["started"] = _kind("started")
    participant: str
    calibration: str
    """The check's id."""


@dataclass(frozen=True, slots=True, kw_only=True)
class CalibrationFinished(TopicPayload):
    """A calibration check finished: its summary, as the ``calibrate`` reply has it."""

    topic: ClassVar[Topic] = Topic.CALIBRATION
    event: Literal["finished"] = _kind("finished")
    calibration: str
    """The check's id."""
    participant: str
    face: TargetHits
    tablet: TargetHits
    correction_deg: tuple[float, float]
    """The adaptive detector's offset from these frames, (yaw, pitch) degrees."""
    estimated: bool
    """Whether the adaptive detector estimated an offset at all."""
    gain: float | None
    """The mean corrected hit rate minus the mean hit rate; None without gaze."""
    improves: bool
    """Whether the correction brings the hit rates up enough to use it."""
    recording: str | None
    """The check's recording folder; None when recording is off."""


@dataclass(frozen=True, slots=True, kw_only=True)
class CalibrationFailed(TopicPayload):
    """A calibration check failed (the robot gone, no frames, too slow)."""

    topic: ClassVar[Topic] = Topic.CALIBRATION
    event: Literal["failed"] = _kind("failed")
    participant: str
    error: str
    """Why, in one line."""
    calibration: str
    """The check's id."""


def calibration_started(check_id: str, participant: str) -> CalibrationStarted:
    """A check's start."""
    return CalibrationStarted(participant=participant, calibration=check_id)


def calibration_finished(
    check_id: str, participant: str, summary: CalibrationSummary, recording: Path | None
) -> CalibrationFinished:
    """A check's summary (:meth:`~gazed.core.calibration.CalibrationSummary.fields`)."""
    return CalibrationFinished(
        calibration=check_id,
        participant=participant,
        face=_hits(summary.face),
        tablet=_hits(summary.tablet),
        correction_deg=summary.correction_deg,
        estimated=summary.estimated,
        gain=summary.gain,
        improves=summary.improves,
        recording=None if recording is None else str(recording),
    )


def calibration_failed(check_id: str, participant: str, error: str) -> CalibrationFailed:
    """A check's failure, ``error`` the line that says why."""
    return CalibrationFailed(participant=participant, error=error, calibration=check_id)


def _hits(target: TargetResult) -> TargetHits:
    return TargetHits(
        frames=target.frames,
        gaze_frames=target.gaze_frames,
        hit_rate=target.hit_rate,
        offset_deg=target.offset_deg,
        corrected_hit_rate=target.corrected_hit_rate,
    )


# --- health -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class Health(TopicPayload):
    """The daemon's health, every ``events.health_s`` (also the ``status`` reply's)."""

    topic: ClassVar[Topic] = Topic.HEALTH
    frames_in: int
    """Frames the robot delivered."""
    frames_rejected: int
    """Bad size, repeated timestamps."""
    frames_skipped: int
    """Stale frames the latest-frame slot dropped because inference was busy."""
    inference_ms: float | None
    """The median of the last 50 frames, milliseconds; None before any."""
    fps_processed: float
    """Frames whose gaze was estimated, per second over the last 5 s."""
    provider: str
    """What runs the model."""
    robot_connected: bool
    recording_ok: bool
    """False once the latest recording could not be written or made."""
    recording_error: str | None
    """Why, or None."""
    images_dropped: int
    """Camera images a slow disk could not take in this session."""
    subscription_floods: int
    """Resets of the events socket for a subscription flood and relay restarts, since start."""
    subscribers: int
    """The connections open on the events socket now."""
    events_unpublishable: int
    """Events that could not be packed, since start (their ``seq`` stays a gap)."""
    accept_failures: int
    """Connections a listener could not accept since start (out of file descriptors)."""
    control_refused: int
    """Connections to the control socket refused at its cap since start."""


def health(
    pipeline: Mapping[str, Any],
    recording: Mapping[str, Any],
    *,
    subscription_floods: int,
    subscribers: int,
    events_unpublishable: int,
    accept_failures: int,
    control_refused: int,
) -> Health:
    """Health from the pipeline's counters (``Pipeline.health``), the recording's
    (``SessionManager.recording``) and the sockets'."""
    return Health(
        frames_in=pipeline["frames_in"],
        frames_rejected=pipeline["frames_rejected"],
        frames_skipped=pipeline["frames_skipped"],
        inference_ms=pipeline["inference_ms"],
        fps_processed=pipeline["fps_processed"],
        provider=pipeline["provider"],
        robot_connected=pipeline["robot_connected"],
        recording_ok=recording["recording_ok"],
        recording_error=recording["recording_error"],
        images_dropped=recording["images_dropped"],
        subscription_floods=subscription_floods,
        subscribers=subscribers,
        events_unpublishable=events_unpublishable,
        accept_failures=accept_failures,
        control_refused=control_refused,
    )


PAYLOADS: tuple[type[TopicPayload], ...] = (
    SessionStarted,
    SessionEnded,
    PageShown,
    PageAdvanced,
    StateChanged,
    Gaze,
    Mark,
    CalibrationStarted,
    CalibrationFinished,
    CalibrationFailed,
    Health,
)
"""Every payload class, one per topic and kind (docs/events.md's table, row by row)."""


def kind_of(cls: type[TopicPayload]) -> str | None:
    """The ``event`` field's value of a topic's kind; None for a topic of one shape."""
    for spec in dataclasses.fields(cls):  # type: ignore[arg-type]
        if spec.name == "event":
            return str(spec.default)
    return None


_KINDS: dict[str, dict[str | None, type[TopicPayload]]] = {
    topic.value: {kind_of(cls): cls for cls in PAYLOADS if cls.topic is topic} for topic in Topic
}
"""Each topic's payload classes by their ``event`` (None: the topic's one shape)."""


def read(topic: str, payload: Mapping[str, Any]) -> Event[Any]:
    """A decoded message (:func:`~gazed.service.bus.events.decode`) as its typed event.

    A field missing or of another type, an unknown topic or kind, or another schema
    version is one ValueError naming the topic and the field; fields this reader does not
    know are kept in :attr:`Event.extra`."""
    where = f"a {topic!r} event"
    kinds = _KINDS.get(topic)
    if kinds is None:
        raise ValueError(f"an event of unknown topic {topic!r}; known: {', '.join(_KINDS)}")
    envelope = read_fields(ENVELOPE[:1], payload, where, "")  # the version first
    if envelope["v"] != SCHEMA_VERSION:
        raise ValueError(
            f"{where} of schema version {envelope['v']}; this reader reads {SCHEMA_VERSION}"
        )
    envelope.update(read_fields(ENVELOPE[1:], payload, where, ""))
    kind = payload.get("event") if None not in kinds else None
    cls = kinds.get(kind) if isinstance(kind, str | None) else None
    if cls is None:
        said = "missing" if "event" not in payload else shown(kind)
        expected = " or ".join(repr(k) for k in kinds)
        raise ValueError(f"{where}: field 'event' is {said}, expected {expected}")
    known = {spec.wire for spec in (*ENVELOPE, *specs(cls))}
    return Event(
        **envelope,
        payload=cls(**read_fields(specs(cls), payload, where, "")),
        extra={k: v for k, v in payload.items() if k not in known},
    )

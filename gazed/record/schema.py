"""The records of ``session.jsonl`` (docs/recording.md), each kind built in one place.

A builder returns a :class:`Record`: its :class:`Kind` and its fields in their order on
disk; the :class:`~gazed.record.writer.Recorder` numbers and writes it. :func:`check` is
the reader's side: what a record must carry to be read back.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

from gazed.config import Config
from gazed.core.detector import State
from gazed.core.geometry import Vec3
from gazed.core.labels import LabelledSample
from gazed.core.pages import Mode, PageAdvanced, PageShown, Reason, StateChanged

FORMAT_VERSION = 1
INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1
"""Every integer of a recording is within int64 (the writer's times and numbers are), so
that no reader meets one too large for a float or a NumPy array."""
START_SECTIONS = ("detector", "adaptive", "smoothing", "scenario", "gaze", "geometry", "aoi")
"""The configuration's sections the start record repeats (the parameters)."""


class Kind(StrEnum):
    """A record's ``type``."""

    START = "start"
    FRAME = "frame"
    SAY = "say"
    ANCHORS = "anchors"
    PAGE = "page"
    STATE = "state"
    COMPLETION = "completion"
    BUTTON = "button"
    MARK = "mark"
    WATCHDOG = "watchdog"
    ADVANCE = "advance"
    CLOCK_STEP = "clock_step"
    CALIBRATION = "calibration"
    END = "end"


_TIMED = frozenset(
    {Kind.FRAME, Kind.PAGE, Kind.STATE, Kind.ADVANCE, Kind.COMPLETION, Kind.BUTTON, Kind.MARK}
)
"""The kinds that happen at a moment on the frame clock (``t_us``)."""
_OF_A_PAGE = _TIMED - {Kind.FRAME}
"""The kinds that name their ``page``."""


@dataclass(frozen=True, slots=True)
class Record:
    """One record before the writer numbers it."""

    kind: Kind
    fields: Mapping[str, Any]
    """Everything but ``type`` and ``n``, in the order written."""


@dataclass(frozen=True, slots=True)
class Measured:
    """What the vision path measured in a frame beside its angles (a simulated frame has
    none of it)."""

    seq: int
    """The frame's number from the camera (or the video)."""
    yaw_spread: float | None
    pitch_spread: float | None
    face: Sequence[float] | None
    """``[x_min, y_min, x_max, y_max, score]``, None when no face was found."""
    timings_ms: Mapping[str, float]
    """Milliseconds per stage."""

    @classmethod
    def of(cls, seq: int, estimate: Estimated, timings_ms: Mapping[str, float]) -> Measured:
        """What an estimator's result (``gazed.vision.estimator.GazeEstimate``) adds to its
        frame's record."""
        face = estimate.face
        return cls(
            seq,
            estimate.yaw_spread_deg,
            estimate.pitch_spread_deg,
            None if face is None else [*face.box, face.score],
            timings_ms,
        )


class _Face(Protocol):
    @property
    def box(self) -> Sequence[float]: ...

    @property
    def score(self) -> float: ...


class Estimated(Protocol):
    """The record's view of an estimator's result (the record layer imports no vision)."""

    @property
    def yaw_spread_deg(self) -> float | None: ...

    @property
    def pitch_spread_deg(self) -> float | None: ...

    @property
    def face(self) -> _Face | None: ...


def start(
    config: Config,
    *,
    session: str,
    participant: str,
    condition: Mode,
    timeouts_us: Sequence[int],
    host_us: int | None = None,
) -> Record:
    """The first record: the format version and the parameters as run."""
    params = config.as_dict()
    fields: dict[str, Any] = {
        "format": FORMAT_VERSION,
        "session": session,
        "participant": participant,
        "condition": condition.value,
        **{name: params[name] for name in START_SECTIONS},
        "timeouts_us": list(timeouts_us),
    }
    return Record(Kind.START, _given(fields, host_us=host_us))


def frame(
    sample: LabelledSample,
    *,
    yaw_raw: float | None,
    pitch_raw: float | None,
    eye: Vec3 | None,
    page: int | None,
    late: bool = False,
    measured: Measured | None = None,
    received_us: int | None = None,
    latency_ms: float | None = None,
) -> Record:
    """A processed frame: its raw gaze, the core's sample of it (``t_us`` is the sample's)
    and the page it counted for; ``received_us`` and ``latency_ms`` are the live run's.

    A field not given (what only the live run or the vision path knows) is left out, so a
    simulated recording has no such fields; every writer's frames have the fields that
    are there in the one order of docs/recording.md."""
    fields: dict[str, Any] = {"t_us": sample.t_us}
    if measured is not None:
        fields["seq"] = measured.seq
    if received_us is not None:
        fields["received_us"] = received_us
    fields |= {"yaw_raw": yaw_raw, "pitch_raw": pitch_raw}
    if measured is not None:
        face = measured.face
        fields["yaw_spread"] = measured.yaw_spread
        fields["pitch_spread"] = measured.pitch_spread
        fields["face"] = None if face is None else list(face)
    fields |= {"eye": None if eye is None else list(eye), **sample.fields()}
    fields |= {"page": page, "late": late}
    if measured is not None:
        fields["timings_ms"] = dict(measured.timings_ms)
    if latency_ms is not None:
        fields["latency_ms"] = latency_ms
    return Record(Kind.FRAME, fields)


def say(page: int, text: str, *, start_us: int, end_us: int) -> Record:
    """The transition sentence the robot said before a page."""
    return Record(Kind.SAY, {"page": page, "text": text, "start_us": start_us, "end_us": end_us})


def anchors(
    source: str,
    face: Sequence[tuple[float, float, Vec3 | None]],
    tablet: Sequence[tuple[float, float, Vec3 | None]],
) -> Record:
    """The calibration check's frames a session starts from (``detector.kind = "adaptive"``):
    raw yaw, raw pitch and eye of each frame at the face target and at the tablet target."""

    def rows(frames: Sequence[tuple[float, float, Vec3 | None]]) -> list[list[Any]]:
        return [[yaw, pitch, None if eye is None else list(eye)] for yaw, pitch, eye in frames]

    return Record(Kind.ANCHORS, {"source": source, "face": rows(face), "tablet": rows(tablet)})


def page_shown(
    event: PageShown,
    *,
    transition_us: int | None,
    deadline_us: int | None,
    url: str | None = None,
) -> Record:
    """A page shown (its ``url`` is the live run's)."""
    fields = _given({"event": "shown", "page": event.page, "t_us": event.t_us}, url=url)
    return Record(Kind.PAGE, {**fields, "transition_us": transition_us, "deadline_us": deadline_us})


def state(event: StateChanged) -> Record:
    """The detector's state changed on a page."""
    states = {"from": event.from_state.value, "to": event.to_state.value}
    return Record(Kind.STATE, {"page": event.page, "t_us": event.t_us, **states})


def advance(event: PageAdvanced, *, acted_us: int | None = None) -> Record:
    """A page advanced; ``acted_us``: when the live run acted on it."""
    fields = {"page": event.page, "t_us": event.t_us, "reason": event.reason.value}
    return Record(Kind.ADVANCE, _given(fields, acted_us=acted_us))


def completion(page: int, t_us: int) -> Record:
    """Button mode: the shadow detector's would-be completion of a page."""
    return Record(Kind.COMPLETION, {"page": page, "t_us": t_us})


def button(page: int, t_us: int, *, on_page: int) -> Record:
    """The tablet's button pressed on ``page`` while ``on_page`` was shown."""
    return Record(Kind.BUTTON, {"page": page, "t_us": t_us, "on_page": on_page})


def mark(page: int, t_us: int, *, after_advance: bool = False, label: str | None = None) -> Record:
    """The experimenter marked the end of reading a page; ``after_advance``: after the page
    advanced, while it was still on the tablet (the robot speaking the transition);
    ``label``: the experimenter's words for it (a recording before labels has none)."""
    fields: dict[str, Any] = {"page": page, "t_us": t_us}
    if after_advance:
        fields["after_advance"] = True
    if label is not None:
        fields["label"] = label
    return Record(Kind.MARK, fields)


def watchdog(page: int, *, deadline_us: int, fired_us: int, newest_frame_us: int | None) -> Record:
    """A page's watchdog fired after its grace."""
    return Record(
        Kind.WATCHDOG,
        {
            "page": page,
            "deadline_us": deadline_us,
            "fired_us": fired_us,
            "newest_frame_us": newest_frame_us,
        },
    )


def calibration(
    check: str,
    participant: str,
    *,
    windows_us: Mapping[str, tuple[int, int]],
    summary: Mapping[str, Any] | None,
    error: str | None,
) -> Record:
    """The calibration check's result (its own recording, docs/calibration.md): the window
    of frames taken at each target reached, the summary (None when the check failed) and
    why it failed (None when it did not)."""
    fields: dict[str, Any] = {"calibration": check, "participant": participant}
    for target in ("face", "tablet"):
        window = windows_us.get(target)
        fields[f"{target}_us"] = None if window is None else list(window)
    if summary is not None:
        fields |= summary
    return Record(Kind.CALIBRATION, {**fields, "error": error})


def clock_step(correction_us: int, *, host_us: int) -> Record:
    """The robot's clock stepped; ``correction_us`` is now added to every capture time."""
    return Record(Kind.CLOCK_STEP, {"correction_us": correction_us, "host_us": host_us})


def end(reason: str, *, host_us: int | None = None) -> Record:
    """The last record: why the session ended (``finished``, ``stopped``, ``shutdown``)."""
    return Record(Kind.END, _given({"reason": reason}, host_us=host_us))


def _given(fields: dict[str, Any], **optional: Any) -> dict[str, Any]:
    """``fields`` and, after them, the ``optional`` ones that are not None."""
    return fields | {name: value for name, value in optional.items() if value is not None}


def check(record: Mapping[str, Any]) -> None:
    """Raise ValueError, saying what is missing, for a record a reader cannot use; a kind
    this gazed does not know is left alone (a later gazed may add one to format 1)."""
    try:
        kind = Kind(record["type"])
    except ValueError:
        return
    if kind in _TIMED:
        _integer(record, "t_us", kind)
    if kind in _OF_A_PAGE:
        _integer(record, "page", kind)
    if kind is Kind.SAY:
        _integer(record, "start_us", kind)
        _integer(record, "end_us", kind)
    if kind is Kind.ANCHORS:
        _anchor_rows(record)
    if kind is Kind.ADVANCE:
        _one_of(record, "reason", Reason, kind)
    if kind is Kind.STATE:
        _one_of(record, "from", State, kind)
        _one_of(record, "to", State, kind)
    if kind is Kind.START:
        _timeouts(record)
    if kind is Kind.FRAME:
        _frame_fields(record)
    if kind is Kind.PAGE:
        for name in ("transition_us", "deadline_us"):
            if record.get(name) is not None:
                _integer(record, name, kind)
        transition = record.get("transition_us")
        if transition is not None and transition < 0:
            # A duration: the replay waits it after the page before's advance.
            raise ValueError(
                "the page record's transition_us must be null or >= 0 (the microseconds "
                "from the previous page's advance)"
            )


def _integer(record: Mapping[str, Any], name: str, kind: Kind) -> None:
    value = record.get(name)
    if not isinstance(value, int) or isinstance(value, bool):
        raise ValueError(f"the {kind} record has no integer {name}")


def _timeouts(record: Mapping[str, Any]) -> None:
    timeouts = record.get("timeouts_us")
    if not (
        isinstance(timeouts, list)
        and timeouts
        and all(isinstance(t, int) and not isinstance(t, bool) and t > 0 for t in timeouts)
    ):
        raise ValueError(
            "the start record's timeouts_us must be the page timeouts: a non-empty list of "
            "positive integers (microseconds)"
        )


_FRAME_NUMBERS = {
    "yaw_raw": 180.0,
    "pitch_raw": 180.0,
    "yaw": 180.0,
    "pitch": 180.0,
    "yaw_spread": 360.0,
    "pitch_spread": 360.0,
    "x": sys.float_info.max,
    "y": sys.float_info.max,
}
"""A frame's numbers that replay and report read, with their largest magnitude (angles
in degrees, spreads in degrees, the plane's coordinates in metres)."""


def _frame_fields(record: Mapping[str, Any]) -> None:
    """A frame's fields that are read as numbers, checked deeply: each null (no gaze, or a
    writer that did not know it) or a finite number within its range. A field absent is
    null, as older recordings may leave it out."""
    for name, limit in _FRAME_NUMBERS.items():
        value = record.get(name)
        if value is not None and not _finite(value, limit):
            raise ValueError(
                f"the frame record's {name} must be null or a finite number within "
                f"[-{limit:g}, {limit:g}]"
            )
    eye = record.get("eye")
    if eye is not None and not (
        isinstance(eye, list) and len(eye) == 3 and all(_finite(v, _LARGEST) for v in eye)
    ):
        raise ValueError("the frame record's eye must be null or [x, y, z], three finite numbers")
    for name in ("seq", "page"):
        if record.get(name) is not None:
            _integer(record, name, Kind.FRAME)
    if not isinstance(record.get("aoi"), str | None):
        raise ValueError("the frame record's aoi must be null or a string")
    if not isinstance(record.get("late", False), bool):
        raise ValueError("the frame record's late must be true or false")


ANCHOR_ROW = (
    "[yaw, pitch, eye]: yaw and pitch raw degrees, finite numbers within [-180, 180]; "
    "eye null or [x, y, z], three finite numbers"
)
"""What each row of an ``anchors`` record is, as the reader's error says it."""
_LARGEST = sys.float_info.max


def _anchor_rows(record: Mapping[str, Any]) -> None:
    """An ``anchors`` record is read into the calibrator as numbers: every row is checked
    here, so a damaged one is the reader's one error line, not a failure in a replay."""
    if not isinstance(record.get("source"), str):
        raise ValueError("the anchors record has no string source (the calibration check)")
    for target in ("face", "tablet"):
        rows = record.get(target)
        if not isinstance(rows, list):
            raise ValueError(f"the anchors record has no list {target}: rows of {ANCHOR_ROW}")
        for number, row in enumerate(rows, start=1):
            if not (
                isinstance(row, list)
                and len(row) == 3
                and all(_finite(angle, 180.0) for angle in row[:2])
                and (
                    row[2] is None
                    or (
                        isinstance(row[2], list)
                        and len(row[2]) == 3
                        and all(_finite(v, _LARGEST) for v in row[2])
                    )
                )
            ):
                raise ValueError(f"the anchors record's {target} row {number} must be {ANCHOR_ROW}")


def _finite(value: Any, limit: float) -> bool:
    """Whether ``value`` is a number (not a boolean) within ``[-limit, limit]``: never NaN
    nor infinite, and compared before any conversion (an integer of JSON may be too large
    for a float)."""
    return (
        isinstance(value, int | float) and not isinstance(value, bool) and -limit <= value <= limit
    )


def _one_of(record: Mapping[str, Any], name: str, values: type[StrEnum], kind: Kind) -> None:
    if record.get(name) not in tuple(values):
        allowed = ", ".join(values)
        raise ValueError(f"the {kind} record's {name} must be one of {allowed}")

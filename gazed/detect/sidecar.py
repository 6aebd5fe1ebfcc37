"""``gazed detect``'s engine: the detection core answering JSON lines (docs/detect.md).

:class:`Sidecar` answers each line with exactly one reply and does nothing else: no I/O,
no clock, no asyncio (:mod:`gazed.cli.detect` reads and writes the lines). Its decisions
are the core's, so that fed a replay's frames and page times it decides what the replay
decides (docs/detect.md, "The same decisions as a replay").
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from typing import Any, Final

from gazed.config import Config
from gazed.config.builders import calibrator, gaze_mapper
from gazed.core.adaptive import AnchorKind, OffsetCalibrator
from gazed.core.aoi import Aoi
from gazed.core.detector import State, StateDetector
from gazed.core.geometry import Vec3
from gazed.core.labels import larger_spread
from gazed.core.pages import Mode, PageAdvanced, PageSequence
from gazed.core.timebase import to_us
from gazed.detect.anchors import CheckWindows
from gazed.errors import RequestError
from gazed.text import refusal, unencodable

MAX_LINE_BYTES: Final = 65_536
"""The longest line answered, its newline included: a client cannot make the sidecar hold
more than this of one line (the command discards the rest of a longer one)."""
MAX_PER_SESSION: Final = 100_000
"""The most ``say`` lines, the most ``anchors`` lines and the most ``page`` lines one
session takes: the adaptive detector keeps speech and pages until frames with gaze sort
them, so a client that sends only those could otherwise grow it without end."""
MAX_ANGLE_DEG: Final = 180.0
# The largest finite float: JSON integers are unbounded, and one beyond it (10**400) cannot
# become a float, so a number is checked against it, never converted first.
MAX_NUMBER: Final = sys.float_info.max
# Times are signed 64-bit integers, as every client language has them.
T_MIN_US: Final = -(2**63)
T_MAX_US: Final = 2**63 - 1

KINDS: Final = ("session", "say", "anchors", "page", "frame")
_FIELDS: Final = {
    "session": frozenset({"kind", "participant"}),
    "say": frozenset({"kind", "t_us", "end_us"}),
    "anchors": frozenset({"kind", "target", "t_us", "end_us"}),
    "page": frozenset({"kind", "page", "t_us"}),
    "frame": frozenset({"kind", "t_us", "yaw", "pitch", "spread_yaw", "spread_pitch", "eye"}),
}
_OK: Final = '{"ok": true}'
_MISSING: Final = object()


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name}: JSON has no nan or infinity")


_decode: Callable[[str], Any] = json.JSONDecoder(parse_constant=_reject_constant).decode
"""One decoder for every line (``json.loads`` with an option builds a new one per call)."""


def _shown(value: object) -> str:
    """A bad value as an error quotes it: JSON, at most 40 characters of it."""
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "an object"
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _time(message: dict[str, Any], key: str, kind: str) -> int:
    value = message.get(key, _MISSING)
    if value is _MISSING:
        article = "an" if kind[0] in "aeiou" else "a"
        raise RequestError(
            f"{article} {kind} line needs {key!r}: integer microseconds on the frame clock"
        )
    if type(value) is not int or not T_MIN_US <= value <= T_MAX_US:
        raise RequestError(
            f"{kind} {key} = {_shown(value)}: must be an integer number of microseconds "
            "(a signed 64-bit integer, no fraction, not a string or a boolean)"
        )
    return value


def _interval(message: dict[str, Any], kind: str, what: str) -> tuple[int, int]:
    """A line's ``[t_us, end_us)``, each checked by :func:`_time`, the end not before the
    start; ``what`` names the interval in the error."""
    start_us = _time(message, "t_us", kind)
    end_us = _time(message, "end_us", kind)
    if end_us < start_us:
        raise RequestError(
            f"{kind} end_us = {end_us} is before its t_us = {start_us}: {what} is "
            "[t_us, end_us), end_us >= t_us"
        )
    return start_us, end_us


def _angle(message: dict[str, Any], key: str) -> float | None:
    value = message.get(key, _MISSING)
    if value is None:
        return None
    if value is _MISSING:
        raise RequestError(f"a frame line needs {key!r}: raw model degrees, or null without a face")
    kind = type(value)
    if (kind is not float and kind is not int) or not -MAX_ANGLE_DEG <= value <= MAX_ANGLE_DEG:
        raise RequestError(
            f"frame {key} = {_shown(value)}: must be a number of degrees within [-180, 180], "
            "or null for a frame without a face"
        )
    return float(value)


def _spread(message: dict[str, Any], key: str) -> float | None:
    value = message.get(key)
    if value is None:
        return None
    kind = type(value)
    if (kind is not float and kind is not int) or not 0.0 <= value <= MAX_NUMBER:
        raise RequestError(
            f"frame {key} = {_shown(value)}: must be a finite number of degrees >= 0, or null"
        )
    return float(value)


def _eye(message: dict[str, Any]) -> Vec3 | None:
    value = message.get("eye")
    if value is None:
        return None
    if (
        type(value) is not list
        or len(value) != 3
        or not all(
            (type(v) is float or type(v) is int) and -MAX_NUMBER <= v <= MAX_NUMBER for v in value
        )
    ):
        raise RequestError(
            f"frame eye = {_shown(value)}: must be [x, y, z], three finite numbers "
            "(metres, camera frame), or null"
        )
    return (float(value[0]), float(value[1]), float(value[2]))


def _error(message: str) -> str:
    return json.dumps({"error": message})


class Sidecar:
    """Answers ``gazed detect``'s input lines, one reply line per input line.

    Starts with a session already open (as if a ``session`` line had come first), so a
    client that serves one participant may send pages and frames straight away.

    A session has one gaze mapper and one calibrator (algorithm.md 3-8, and 11 for
    ``detector.kind = "adaptive"``); each page line starts a one-page
    :class:`~gazed.core.pages.PageSequence` over the session's detector, with the
    calibrator as its observer, armed at the page's show time. Every line is checked in
    full before anything changes: a malformed line is answered ``{"error": ...}`` and
    leaves the session as it was.
    """

    __slots__ = (
        "_anchors",
        "_calibrator",
        "_check",
        "_config",
        "_detector",
        "_last_frame_us",
        "_last_page_us",
        "_mapper",
        "_page",
        "_pages",
        "_says",
        "_sequence",
        "_timeout_us",
        "participant",
        "sessions",
    )

    def __init__(self, config: Config) -> None:
        self._config = config
        self._timeout_us = to_us(config.scenario.timeout_s)
        self.sessions = 0
        """How many ``session`` lines began a session."""
        self._new_session(None)

    def _new_session(self, participant: str | None) -> None:
        config = self._config
        self.participant = participant
        """The participant the current session's ``session`` line named (None before one)."""
        self._calibrator = calibrator(config)
        self._mapper = gaze_mapper(config, self._calibrator)
        self._detector = StateDetector(config.detector.params())
        self._sequence: PageSequence | None = None
        self._page: int | None = None
        self._last_frame_us: int | None = None
        self._last_page_us: int | None = None
        self._says = 0
        self._anchors = 0
        self._pages = 0
        self._check = CheckWindows()

    @property
    def calibrator(self) -> OffsetCalibrator | None:
        """The current session's offset estimate (``detector.kind = "adaptive"``), None for
        the paper's detector."""
        return self._calibrator

    def answer(self, line: str | bytes) -> str:
        """The reply to one input line, as one line of JSON without its newline."""
        if len(line) > MAX_LINE_BYTES:
            return _error(
                f"line longer than {MAX_LINE_BYTES} bytes: one JSON object per line, "
                "at most that long with its newline"
            )
        try:
            message = _decode(line.decode() if isinstance(line, bytes) else line)
        except RecursionError:
            return _error("not JSON: nested too deeply; a line is one flat JSON object")
        except UnicodeDecodeError:
            return _error("not UTF-8 text: a line is one JSON object in UTF-8")
        except ValueError as why:  # JSONDecodeError, and the nan and inf refused above
            return _error(f"not JSON: {why}; each line must be one JSON object")
        if type(message) is not dict:
            return _error(f'a line must be a JSON object with a "kind", got {_shown(message)}')
        kind = message.get("kind")
        # A frame line holds numbers only (a string anywhere in it is refused by its checks):
        # the one kind sent at the camera's rate is not walked.
        if kind != "frame" and (where := unencodable(message)) is not None:
            return _error(refusal(where))
        try:
            if kind == "frame":  # nearly every line: first
                return self._frame(message)
            if kind == "page":
                return self._show(message)
            if kind == "say":
                return self._say(message)
            if kind == "anchors":
                return self._anchor(message)
            if kind == "session":
                return self._session(message)
        except RequestError as why:
            return _error(str(why))
        if kind is None:
            return _error(f'a line needs a "kind": one of {", ".join(KINDS)}')
        return _error(f"kind = {_shown(kind)} is not one of {', '.join(KINDS)}")

    # --- the lines ------------------------------------------------------------------------

    @staticmethod
    def _fields(message: dict[str, Any], kind: str) -> None:
        allowed = _FIELDS[kind]
        if not message.keys() <= allowed:
            unknown = sorted(set(message) - allowed)
            raise RequestError(
                f"{kind} line: unknown field {_shown(unknown[0])}; "
                f"allowed: {', '.join(sorted(allowed))}"
            )

    def _session(self, message: dict[str, Any]) -> str:
        self._fields(message, "session")
        participant = message.get("participant", _MISSING)
        if type(participant) is not str:
            raise RequestError(
                'a session line needs "participant": a string naming who takes part'
                + ("" if participant is _MISSING else f", got {_shown(participant)}")
            )
        self._new_session(participant)
        self.sessions += 1
        return _OK

    def _say(self, message: dict[str, Any]) -> str:
        self._fields(message, "say")
        start_us, end_us = _interval(message, "say", "the speech")
        self._says = self._count(self._says, "say")
        if self._calibrator is not None:
            self._calibrator.say(start_us, end_us)
        return _OK

    def _anchor(self, message: dict[str, Any]) -> str:
        self._fields(message, "anchors")
        target = message.get("target", _MISSING)
        if type(target) is not str or target not in ("face", "tablet"):
            raise RequestError(
                'an anchors line needs "target": "face" (the robot\'s eyes) or "tablet" '
                "(the tablet's dot)" + ("" if target is _MISSING else f", got {_shown(target)}")
            )
        start_us, end_us = _interval(message, "anchors", "the look")
        shown = self._last_page_us
        if shown is not None and start_us < shown:
            raise RequestError(
                f"anchors t_us = {start_us} is before the last page's show ({shown}): an "
                "anchors line comes before the page line after its frames"
            )
        at = self._check.check(start_us, end_us)
        self._anchors = self._count(self._anchors, "anchors")
        kind = AnchorKind(target)
        held = self._check.add(at, kind, start_us, end_us)
        if self._calibrator is not None:  # the paper's detector takes no anchors
            for _, yaw, pitch, eye in held:
                self._mapper.anchor(kind, yaw, pitch, eye)
        return _OK

    @staticmethod
    def _count(lines: int, kind: str) -> int:
        if lines >= MAX_PER_SESSION:
            raise RequestError(
                f"a session takes at most {MAX_PER_SESSION} {kind} lines; "
                'start a new one with {"kind": "session", ...}'
            )
        return lines + 1

    def _show(self, message: dict[str, Any]) -> str:
        self._fields(message, "page")
        page = message.get("page", _MISSING)
        if type(page) is not int or not 1 <= page <= T_MAX_US:
            raise RequestError(
                'a page line needs "page": the page\'s number, an integer from 1 to 2^63 - 1'
                + ("" if page is _MISSING else f", got {_shown(page)}")
            )
        t_us = _time(message, "t_us", "page")
        for what, before in (("frame", self._last_frame_us), ("page", self._last_page_us)):
            if before is not None and t_us < before:
                raise RequestError(
                    f"page t_us = {t_us} is before the last {what}'s ({before}): a page is "
                    "shown at or after every frame and page already sent"
                )
        self._pages = self._count(self._pages, "page")
        self._check.clear()
        sequence = self._sequence
        if sequence is not None and sequence.active:
            # The client moved on without the core's advance. A deadline it had reached is
            # the page's timeout, at the deadline, as a replay would take it; before it,
            # the page left the screen now. Either way the page line's reply is only "ok".
            watchdog = sequence.watchdog
            assert watchdog is not None
            if watchdog.expired(t_us):
                sequence.timeout()
            elif self._calibrator is not None:
                self._calibrator.finished(t_us)
        sequence = PageSequence(1, self._detector, self._timeout_us, Mode.GAZE, self._calibrator)
        sequence.show(t_us)
        self._sequence = sequence
        self._page = page
        self._last_page_us = t_us
        return _OK

    def _frame(self, message: dict[str, Any]) -> str:
        if not message.keys() <= _FIELDS["frame"]:
            self._fields(message, "frame")
        t_us = _time(message, "t_us", "frame")
        yaw = _angle(message, "yaw")
        pitch = _angle(message, "pitch")
        if (yaw is None) is not (pitch is None):
            raise RequestError(
                "frame: yaw and pitch are both numbers, or both null (no face); got only "
                + ("pitch" if yaw is None else "yaw")
            )
        spread = larger_spread(_spread(message, "spread_yaw"), _spread(message, "spread_pitch"))
        eye = _eye(message)
        if eye is None and yaw is not None and self._mapper.needs_eye:
            raise RequestError(
                'frame: geometry.eye = "face" needs "eye": [x, y, z] (metres, camera frame) '
                "on every frame with gaze"
            )
        last = self._last_frame_us
        if last is not None and t_us < last:
            raise RequestError(
                f"frame t_us = {t_us} goes backwards: the previous frame was at {last}; "
                "frames come in capture order (equal times are allowed)"
            )
        self._last_frame_us = t_us
        sequence = self._sequence
        advance: PageAdvanced | None = None
        # The watchdog first (algorithm.md 7): a frame at the deadline does not count.
        if sequence is not None:
            watchdog = sequence.watchdog
            if watchdog is not None and watchdog.expired(t_us):
                advance = sequence.timeout()
        aoi = self._mapper(t_us, yaw, pitch, eye, spread).aoi
        page = "null"
        if sequence is not None and sequence.counts(t_us, aoi):
            page = str(self._page)
            events = sequence.sample(t_us, aoi)
            if events and type(events[-1]) is PageAdvanced:
                advance = events[-1]
        elif aoi is not Aoi.NONE and self._calibrator is not None:
            # A frame with gaze on no page may be the calibration check's (algorithm.md 11.1).
            assert yaw is not None
            assert pitch is not None
            target = self._check.target(t_us)
            if target is None:
                self._check.hold((t_us, yaw, pitch, eye))
            else:
                self._mapper.anchor(target, yaw, pitch, eye)
        state = State.IDLE if sequence is None else sequence.state
        if advance is None:
            done = "null"
        else:
            done = f'{{"reason": "{advance.reason.value}", "t_us": {advance.t_us}}}'
        return (
            f'{{"t_us": {t_us}, "page": {page}, "state": "{state.value}", '
            f'"label": "{aoi.value}", "advance": {done}}}'
        )

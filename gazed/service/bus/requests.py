"""The control requests' contract: one frozen dataclass per command, and the one parser that
makes them from a received map (the control socket's msgpack, the console's JSON).

The parser makes every check once (text, command, fields' types and sizes) and returns a
typed request, which the daemon's one handler of that command answers, or a :class:`Refusal`;
a client sends a class's :meth:`message` and checks nothing (docs/events.md, "Control").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar

from gazed.core.pages import Mode
from gazed.errors import RequestError
from gazed.text import refusal, unencodable

MAX_PARTICIPANT = 64
"""The longest participant id, in characters."""
MAX_LABEL = 64
"""The longest label of a mark, in characters (as a participant id)."""
MAX_SHOWN = 40
"""The most characters of a bad value an error quotes."""


class Command(StrEnum):
    """What a request's ``cmd`` asks for."""

    STATUS = "status"
    START = "start"
    STOP = "stop"
    MARK = "mark"
    CALIBRATE = "calibrate"


@dataclass(frozen=True, slots=True)
class Status:
    """What the daemon does now: ``{"ok": true, "session", "participant", "condition",
    "page", "state", "calibration", ...}`` and the health event's fields."""

    command: ClassVar[Command] = Command.STATUS

    def message(self) -> dict[str, Any]:
        """The map a client sends."""
        return {"cmd": self.command.value}


@dataclass(frozen=True, slots=True)
class Start:
    """A session begins: ``{"ok": true, "session": its id, "calibration": the check it
    starts from, or null}``. Refused while a session or a check runs."""

    command: ClassVar[Command] = Command.START

    participant: str = ""
    """Who takes part, as the recording names them; at most :data:`MAX_PARTICIPANT`
    characters (``""``: anonymous)."""
    condition: Mode | None = None
    """``gaze`` or ``button``; None: the daemon's ``scenario.mode``."""
    calibration: bool = True
    """With ``detector.kind = "adaptive"``: whether the session starts from the
    participant's latest calibration check."""

    def message(self) -> dict[str, Any]:
        """The map a client sends (a field at its default is left out, but the
        participant)."""
        message: dict[str, Any] = {"cmd": self.command.value, "participant": self.participant}
        if self.condition is not None:
            message["condition"] = self.condition.value
        if not self.calibration:
            message["calibration"] = False
        return message


@dataclass(frozen=True, slots=True)
class Stop:
    """The running session ends and its recording is closed: ``{"ok": true, "session":
    its id}``."""

    command: ClassVar[Command] = Command.STOP

    def message(self) -> dict[str, Any]:
        """The map a client sends."""
        return {"cmd": self.command.value}


@dataclass(frozen=True, slots=True)
class Mark:
    """The experimenter's key press, "the participant finished reading the page on screen
    now": ``{"ok": true, "session": its id, "page": K}``; recorded as ground truth."""

    command: ClassVar[Command] = Command.MARK

    label: str | None = None
    """What the experimenter says of the moment (``"question 3"``), at most
    :data:`MAX_LABEL` characters; on the mark event and in the recording when given."""

    def message(self) -> dict[str, Any]:
        """The map a client sends (the label only when given)."""
        message: dict[str, Any] = {"cmd": self.command.value}
        if self.label is not None:
            message["label"] = self.label
        return message


@dataclass(frozen=True, slots=True)
class Calibrate:
    """The calibration check, between sessions: ``{"ok": true, "calibration": its id,
    "participant", "face", "tablet", ...}`` once it has run (docs/calibration.md)."""

    command: ClassVar[Command] = Command.CALIBRATE

    participant: str = ""
    """Whose check it is; at most :data:`MAX_PARTICIPANT` characters."""

    def message(self) -> dict[str, Any]:
        """The map a client sends."""
        return {"cmd": self.command.value, "participant": self.participant}


Request = Status | Start | Stop | Mark | Calibrate
"""A request the parser accepted."""
REQUESTS: dict[Command, type[Request]] = {
    kind.command: kind for kind in (Status, Start, Stop, Mark, Calibrate)
}
"""Each command's request."""


@dataclass(frozen=True, slots=True)
class Refusal:
    """A request the parser refused: ``reason`` is the client's ``error``."""

    reason: str
    command: Command | None = None
    """The command, when the request named one and only a field of it was wrong: a paced
    command's pace is asked first all the same, as for a request that is accepted."""


def parse_request(message: Mapping[Any, Any]) -> Request | Refusal:
    """The typed request a received map asks for, or the first thing wrong with it: text
    that is not UTF-8 anywhere in it, its ``cmd``, then its fields in their order. Keys
    it does not know are ignored."""
    # Text that cannot be encoded would fail later, where it is published or names a file:
    # refused before anything is done with it, whatever the field.
    if (where := unencodable(message)) is not None:
        return Refusal(refusal(where))
    cmd = message.get("cmd")
    if not isinstance(cmd, str) or cmd not in set(Command):
        return Refusal(f"cmd = {_shown(cmd)}: must be one of {', '.join(Command)}")
    command = Command(cmd)
    try:
        return _fields(command, message)
    except RequestError as why:
        return Refusal(str(why), command)


def _fields(command: Command, message: Mapping[Any, Any]) -> Request:
    """``command``'s request with the fields of ``message``, or :class:`RequestError`."""
    match command:
        case Command.START:
            return Start(_participant(message), _condition(message), _calibration(message))
        case Command.CALIBRATE:
            return Calibrate(_participant(message))
        case Command.MARK:
            return Mark(_label(message))
        case _:
            return REQUESTS[command]()


def _participant(message: Mapping[Any, Any]) -> str:
    participant = message.get("participant", "")
    if not isinstance(participant, str) or len(participant) > MAX_PARTICIPANT:
        raise RequestError(
            f"participant = {_shown(participant)}: must be a string of at most "
            f"{MAX_PARTICIPANT} characters"
        )
    return participant


def _label(message: Mapping[Any, Any]) -> str | None:
    label = message.get("label")
    if label is not None and (not isinstance(label, str) or len(label) > MAX_LABEL):
        raise RequestError(
            f"label = {_shown(label)}: must be a string of at most {MAX_LABEL} characters"
        )
    return label


def _condition(message: Mapping[Any, Any]) -> Mode | None:
    if "condition" not in message:
        return None
    condition = message["condition"]
    try:
        return Mode(condition)
    except ValueError:
        raise RequestError(
            f"condition = {_shown(condition)}: must be {' or '.join(Mode)}"
        ) from None


def _calibration(message: Mapping[Any, Any]) -> bool:
    wanted = message.get("calibration", True)
    if not isinstance(wanted, bool):
        raise RequestError(f"calibration = {_shown(wanted)}: must be true or false")
    return wanted


def _shown(value: object) -> str:
    """A bad value as an error quotes it: its repr, at most :data:`MAX_SHOWN` characters of
    it (a request may carry kilobytes of it)."""
    text = repr(value)
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 3] + "..."

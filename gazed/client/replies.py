"""What the client makes of the daemon's replies: a refusal raised with its reason, the
``status`` and ``calibrate`` replies as typed values, and the line of a daemon that does
not answer (docs/client.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from gazed.core.pages import Mode
from gazed.errors import CommandRefused, DaemonUnavailable, UsageError
from gazed.service.bus.curve import ClientCurve
from gazed.service.bus.payloads import CalibrationFinished, Health
from gazed.service.bus.wire import Part, read_fields, specs

CONTROL_S = 3.0
"""How long a client waits for a reply of the control socket by default."""
CALIBRATE_S = 120.0
"""How long ``calibrate`` waits for the check by default."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Status(Part):
    """What the daemon does now (the ``status`` reply): each None between sessions."""

    session: str | None
    participant: str | None
    condition: str | None
    """``gaze`` or ``button``."""
    page: int | None
    """The page on the tablet, 1-based; 0 before the first."""
    state: str | None
    """The detector's state: ``idle``, ``engaged`` or ``disengaged``."""
    calibration: str | None
    """The id of the calibration check running now."""


def mode_of(condition: str | None) -> Mode | None:
    """A session's ``condition`` as its mode (None: the daemon's ``scenario.mode``)."""
    if condition is None:
        return None
    try:
        return Mode(condition)
    except ValueError:
        raise UsageError(f"condition = {condition!r}: must be {' or '.join(Mode)}") from None


def answered(command: str, reply: dict[str, Any]) -> dict[str, Any]:
    """``reply`` when it says ``ok``; else :class:`CommandRefused` with the daemon's
    reason."""
    if not reply.get("ok"):
        raise CommandRefused(f"{command}: refused by gazed: {reply.get('error', reply)}")
    return reply


def status_of(reply: dict[str, Any]) -> tuple[Status, Health]:
    """The ``status`` reply as the session's status and the daemon's health."""
    return _typed(Status, reply), _typed(Health, reply)


def calibration_of(reply: dict[str, Any]) -> CalibrationFinished:
    """The ``calibrate`` reply: the check's summary, as its ``finished`` event has it."""
    finished: CalibrationFinished = _typed(CalibrationFinished, {**reply, "event": "finished"})
    return finished


def _typed(cls: type[Any], reply: dict[str, Any]) -> Any:
    try:
        return cls(**read_fields(specs(cls), reply, "gazed's reply", ""))
    except ValueError as why:  # a daemon of another version
        raise CommandRefused(str(why)) from None


def unavailable(endpoint: str, timeout_s: float, curve: ClientCurve | None) -> DaemonUnavailable:
    """The error of a control socket that did not answer within ``timeout_s``."""
    keys = (
        "; with CURVE: is this client's public key in the daemon's events.curve_allowed_clients, "
        "and is server_key the daemon's public key?"
        if curve is not None
        else ""
    )
    return DaemonUnavailable(
        f"{endpoint}: no reply within {timeout_s:g} s: is gazed run running, and is this its "
        f"events.control (gazed config --config FILE shows it)?{keys}"
    )

"""Events as ``gazed events`` prints them: one row of a table per event, each topic's
fields worded (the publishing side, and the wire format, are :mod:`gazed.service.bus.events`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from gazed.service.bus.events import Topic

TABLE_HEADER = f"{'time':>10}  {'topic':<11} {'seq':>5}  what"
"""The header of ``gazed events``' table: the time (seconds since the session started,
``no session`` between sessions), the topic, the session's event counter, what happened."""


def format_event(topic: str, payload: Mapping[str, Any], time: str | None = None) -> str:
    """One row of ``gazed events``' table (:data:`TABLE_HEADER`); ``time`` as the subscriber
    tells it (only it knows when the session started), else ``t`` on the frame clock."""
    if time is None:
        t = payload.get("t")
        time = "-" if t is None else _number(t, ".3f")
    return f"{time:>10}  {topic:<11} {payload.get('seq', '-')!s:>5}  {_what(topic, payload)}"


def _what(topic: str, payload: Mapping[str, Any]) -> str:
    """The last column: the event's own fields, labelled."""
    if topic == Topic.SESSION:
        return _session(payload)
    if topic == Topic.PAGE:
        reason = f" ({payload['reason']})" if payload.get("reason") else ""
        return f"page {payload.get('page')} {payload.get('event')}{reason}"
    if topic == Topic.STATE:
        return f"page {payload.get('page')} {payload.get('from')} -> {payload.get('to')}"
    if topic == Topic.GAZE:
        yaw, pitch = payload.get("yaw"), payload.get("pitch")
        angles = (
            "no gaze"
            if yaw is None or pitch is None
            else f"yaw {_number(yaw, '6.1f')} pitch {_number(pitch, '6.1f')} deg"
        )
        latency = _number(payload.get("latency_ms"), ".1f")
        return f"{angles}, aoi {payload.get('aoi')}, latency {latency} ms"
    if topic == Topic.HEALTH:
        return _health(payload)
    if topic == Topic.CALIBRATION:
        return _calibration(payload)
    if topic == Topic.MARK:
        return f"page {payload.get('page')} marked read by the experimenter"
    return _rest(payload, set())


def _number(value: Any, spec: str) -> str:
    """``value`` formatted as a number when it is one (the wire may say anything)."""
    is_number = isinstance(value, int | float) and not isinstance(value, bool)
    return format(value, spec) if is_number else str(value)


def _rest(payload: Mapping[str, Any], shown: set[str]) -> str:
    """The fields not shown otherwise, as ``key=value``."""
    hidden = {"v", "seq", "t", "session", *shown}
    return " ".join(f"{k}={v}" for k, v in payload.items() if k not in hidden)


def _session(payload: Mapping[str, Any]) -> str:
    """A session's start (who, which condition, how many pages) or end (why)."""
    session, event = payload.get("session"), payload.get("event")
    if event == "started":
        return (
            f"started {session}: participant {payload.get('participant')!r}, "
            f"condition {payload.get('condition')}, {payload.get('pages')} pages"
        )
    if event == "ended":
        return f"ended {session} ({payload.get('reason')})"
    return f"{event} {session} " + _rest(payload, {"event"})


HEALTH_COUNTS = (
    "images_dropped",
    "subscription_floods",
    "subscribers",
    "events_unpublishable",
    "accept_failures",
    "control_refused",
)
"""The health counts :func:`_health` words only when they are not 0."""
HEALTH_SHOWN = {
    "frames_in",
    "frames_rejected",
    "frames_skipped",
    "inference_ms",
    "fps_processed",
    "provider",
    "robot_connected",
    "recording_ok",
    "recording_error",
    *HEALTH_COUNTS,
}
"""The health fields :func:`_health` words itself; any other follows as ``key=value``."""


def _health(payload: Mapping[str, Any]) -> str:
    """Health in a line: frames, inference, the robot, the recording, then the rest."""
    parts = []
    if "frames_in" in payload:
        parts.append(
            f"frames {payload.get('frames_in')} in, {payload.get('frames_rejected')} rejected, "
            f"{payload.get('frames_skipped')} skipped"
        )
    if "inference_ms" in payload:
        inference = payload.get("inference_ms")
        took = "none yet" if inference is None else f"{_number(inference, '.1f')} ms"
        rate = payload.get("fps_processed")
        processed = "" if rate is None else f", {_number(rate, '.1f')} frames/s processed"
        parts.append(f"inference {took} on {payload.get('provider')}{processed}")
    if "robot_connected" in payload:
        parts.append("robot " + ("connected" if payload.get("robot_connected") else "away"))
    if "recording_ok" in payload:
        failing = f"failing ({payload.get('recording_error')})"
        parts.append("recording " + ("ok" if payload.get("recording_ok") else failing))
    for key in HEALTH_COUNTS:
        if payload.get(key):
            parts.append(f"{key.replace('_', ' ')} {payload[key]}")
    rest = _rest(payload, HEALTH_SHOWN)
    return ", ".join(parts + ([rest] if rest else []))


def _calibration(payload: Mapping[str, Any]) -> str:
    """A calibration event in a line: its hit rates, before and after the correction."""
    who = payload.get("participant")
    what = f"check {payload.get('calibration')} ({who!r}) {payload.get('event')}"
    if payload.get("event") == "failed":
        return f"{what}: {payload.get('error')}"
    if payload.get("event") != "finished":
        return what
    rates = []
    for target in ("face", "tablet"):
        numbers = payload.get(target) or {}
        before, after = numbers.get("hit_rate"), numbers.get("corrected_hit_rate")
        if before is None or after is None:
            rates.append(f"{target} no gaze")
        else:
            rates.append(f"{target} {100 * before:.0f} % -> {100 * after:.0f} %")
    if payload.get("estimated") is False:  # too few looks at the tablet for an offset
        rates.append("no correction estimated")
    return f"{what}: " + ", ".join(rates) + f", improves={payload.get('improves')}"

"""Events as ``gazed events`` prints them: one row of a table per event, each topic's
fields worded (the events' contract is :mod:`gazed.service.bus.events`, their fields
:mod:`gazed.service.bus.payloads`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from gazed.service.bus import payloads
from gazed.service.bus.events import Event

TABLE_HEADER = f"{'time':>10}  {'topic':<11} {'seq':>5}  what"
"""The header of ``gazed events``' table: the time (seconds since the session started,
``no session`` between sessions), the topic, the session's event counter, what happened."""


def format_event(event: Event[Any], time: str | None = None) -> str:
    """One row of ``gazed events``' table (:data:`TABLE_HEADER`); ``time`` as the subscriber
    tells it (only it knows when the session started), else ``t`` on the frame clock."""
    if time is None:
        time = "-" if event.t is None else f"{event.t:.3f}"
    return f"{time:>10}  {event.topic.value:<11} {event.seq!s:>5}  {_what(event)}"


def _what(event: Event[Any]) -> str:
    """The last column: the event's own fields, labelled."""
    p = event.payload
    if isinstance(p, payloads.SessionStarted):
        return (
            f"started {event.session}: participant {p.participant!r}, "
            f"condition {p.condition}, {p.pages} pages"
        )
    if isinstance(p, payloads.SessionEnded):
        return f"ended {event.session} ({p.reason})"
    if isinstance(p, payloads.PageShown):
        return f"page {p.page} shown"
    if isinstance(p, payloads.PageAdvanced):
        return f"page {p.page} advanced" + (f" ({p.reason})" if p.reason else "")
    if isinstance(p, payloads.StateChanged):
        return f"page {p.page} {p.from_state} -> {p.to_state}"
    if isinstance(p, payloads.Gaze):
        angles = (
            "no gaze"
            if p.yaw is None or p.pitch is None
            else f"yaw {p.yaw:6.1f} pitch {p.pitch:6.1f} deg"
        )
        return f"{angles}, aoi {p.aoi}, latency {p.latency_ms:.1f} ms"
    if isinstance(p, payloads.Health):
        return _health(p, event.extra)
    if isinstance(p, payloads.Mark):
        said = "" if p.label is None else f": {p.label}"
        return f"page {p.page} marked read by the experimenter{said}"
    return _calibration(p)  # the one topic left


HEALTH_COUNTS = (
    "images_dropped",
    "subscription_floods",
    "subscribers",
    "events_unpublishable",
    "accept_failures",
    "control_refused",
)
"""The health counts :func:`_health` words only when they are not 0."""


def _health(health: payloads.Health, extra: Mapping[str, Any]) -> str:
    """Health in a line: frames, inference, the robot, the recording, the counts that are
    not 0, then the fields of a newer daemon as ``key=value``."""
    inference = health.inference_ms
    took = "none yet" if inference is None else f"{inference:.1f} ms"
    parts = [
        f"frames {health.frames_in} in, {health.frames_rejected} rejected, "
        f"{health.frames_skipped} skipped",
        f"inference {took} on {health.provider}, {health.fps_processed:.1f} frames/s processed",
        "robot " + ("connected" if health.robot_connected else "away"),
        "recording " + ("ok" if health.recording_ok else f"failing ({health.recording_error})"),
    ]
    for key in HEALTH_COUNTS:
        if count := getattr(health, key):
            parts.append(f"{key.replace('_', ' ')} {count}")
    rest = " ".join(f"{k}={v}" for k, v in extra.items())
    return ", ".join(parts + ([rest] if rest else []))


def _calibration(
    p: payloads.CalibrationStarted | payloads.CalibrationFinished | payloads.CalibrationFailed,
) -> str:
    """A calibration event in a line: its hit rates, before and after the correction."""
    what = f"check {p.calibration} ({p.participant!r}) {p.event}"
    if isinstance(p, payloads.CalibrationFailed):
        return f"{what}: {p.error}"
    if isinstance(p, payloads.CalibrationStarted):
        return what
    rates = []
    for target, hits in (("face", p.face), ("tablet", p.tablet)):
        before, after = hits.hit_rate, hits.corrected_hit_rate
        if before is None or after is None:
            rates.append(f"{target} no gaze")
        else:
            rates.append(f"{target} {100 * before:.0f} % -> {100 * after:.0f} %")
    if not p.estimated:  # too few looks at the tablet for an offset
        rates.append("no correction estimated")
    return f"{what}: " + ", ".join(rates) + f", improves={p.improves}"

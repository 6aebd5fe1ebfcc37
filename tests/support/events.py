"""Events for tests, of the daemon's own payload types (gazed.service.bus.payloads): a
health with every count at 0, a gaze sample, and either in its envelope."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from gazed.service.bus import payloads
from gazed.service.bus.events import SCHEMA_VERSION, Event, Payload


def health(**changes: Any) -> payloads.Health:
    """A healthy daemon's health, but ``changes``."""
    fine = payloads.Health(
        frames_in=0,
        frames_rejected=0,
        frames_skipped=0,
        inference_ms=None,
        fps_processed=0.0,
        provider="CPUExecutionProvider",
        robot_connected=True,
        recording_ok=True,
        recording_error=None,
        images_dropped=0,
        subscription_floods=0,
        subscribers=0,
        events_unpublishable=0,
        accept_failures=0,
        control_refused=0,
    )
    return dataclasses.replace(fine, **changes)


def gaze(
    yaw: float | None = None,
    pitch: float | None = None,
    *,
    aoi: str = "none",
    latency_ms: float = 30.0,
    **changes: Any,
) -> payloads.Gaze:
    """A gaze sample (no point, no spread, no window unless ``changes`` say)."""
    sample = payloads.Gaze(
        yaw=yaw,
        pitch=pitch,
        x=None,
        y=None,
        aoi=aoi,
        spread=None,
        latency_ms=latency_ms,
        window=None,
    )
    return dataclasses.replace(sample, **changes)


P = TypeVar("P", bound=Payload)


def event(payload: P, t: float | None = None, *, seq: int = 0, session: str = "") -> Event[P]:
    """``payload`` in an envelope, as the publisher stamps it."""
    return Event(v=SCHEMA_VERSION, seq=seq, t=t, session=session, payload=payload)

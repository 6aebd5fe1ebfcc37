"""Lab Streaming Layer outlets (``lsl.enabled``): the gaze and the markers.

:class:`LslOutlets`, fed by :meth:`gazed.service.bus.publisher.EventPublisher.listen` on the
event loop, stamps each sample with its event's ``t`` on LSL's clock. pylsl (the ``lsl``
extra) is imported only here, when the outlets open; they are open to the network,
unauthenticated (docs/events.md and docs/security.md, "Lab Streaming Layer").
"""

from __future__ import annotations

import json
import math
import os
import socket
from collections.abc import Mapping
from typing import Any

import structlog

from gazed.core.aoi import Aoi
from gazed.core.clock import FrameClock
from gazed.core.timebase import to_s
from gazed.errors import ConfigError
from gazed.service.bus.events import Event, Topic
from gazed.service.bus.payloads import Gaze
from gazed.service.host_clock import MONOTONIC, HostClock

log = structlog.get_logger("gazed.lsl")

GAZE_STREAM = "gazed-gaze"
MARKER_STREAM = "gazed-markers"

AOI_CODES: Mapping[str, int] = {
    Aoi.NONE.value: 0,
    Aoi.TABLET.value: 1,
    Aoi.FACE.value: 2,
    Aoi.ELSEWHERE.value: 3,
}
"""The ``aoi`` channel's codes (an LSL channel is a number); 0 is a frame without gaze."""

GAZE_CHANNELS: tuple[tuple[str, str], ...] = (
    ("yaw", "degrees"),
    ("pitch", "degrees"),
    ("x", "metres"),
    ("y", "metres"),
    ("aoi", "code"),
    ("spread", "degrees"),
)
"""The gaze outlet's channels, in order, with their units (the stream's description)."""

MARKER_TOPICS = frozenset({Topic.SESSION, Topic.PAGE, Topic.STATE, Topic.MARK})
"""The topics sent as markers (gaze has its own outlet; health and calibration neither)."""

MISSING_PYLSL = "lsl.enabled = true needs pylsl: pip install 'gazed[lsl]'"
CONFIG_VARIABLE = "LSLAPICFG"
"""The environment variable liblsl reads its configuration file's name from."""


class LslTime:
    """Moves an event's ``t`` (seconds on the frame clock) to LSL's clock.

    The frame clock is the daemon's host clock less the clock's offset; LSL's
    ``local_clock()`` is C++'s ``steady_clock``. Both are CLOCK_MONOTONIC on Linux (their
    difference is the microseconds between the two reads), but neither library promises
    it elsewhere, so the difference is measured once, when the outlets open: the two
    clocks run at the same rate, and sampling it again per event would only add the
    jitter of the two reads to every timestamp."""

    __slots__ = ("_clock", "lsl_minus_host_s")

    def __init__(self, clock: FrameClock, lsl_minus_host_s: float) -> None:
        self._clock = clock
        self.lsl_minus_host_s = lsl_minus_host_s
        """``local_clock()`` less the daemon's host clock, seconds."""

    def of(self, t_s: float | None) -> float | None:
        """``t_s`` on LSL's clock; None when it is None or the frame clock is not known
        yet (no frame: the event happened now)."""
        offset_us = self._clock.offset_us
        if t_s is None or offset_us is None:
            return None
        return t_s + offset_us / 1e6 + self.lsl_minus_host_s


def gaze_sample(gaze: Gaze) -> list[float]:
    """A gaze event's channels (:data:`GAZE_CHANNELS`, in its order), NaN for a value it
    lacks."""
    return [
        _number(gaze.yaw),
        _number(gaze.pitch),
        _number(gaze.x),
        _number(gaze.y),
        float(AOI_CODES[gaze.aoi]),
        _number(gaze.spread),
    ]


def marker(event: Event[Any]) -> str:
    """A marker: the event as ``gazed events --json`` prints it, in one compact line."""
    return json.dumps({"topic": event.topic.value, **event.fields()}, separators=(",", ":"))


def _number(value: float | None) -> float:
    return math.nan if value is None else float(value)


class LslOutlets:
    """The two outlets, fed by :meth:`on_event`; :meth:`close` drops them.

    Pushing never waits: liblsl copies the sample into each inlet's queue and sends it
    from its own threads; an inlet that stops reading loses the oldest samples beyond
    the outlet's buffer (360 s of gaze, 36,000 markers), never the pipeline's time."""

    def __init__(
        self,
        clock: FrameClock,
        fps: float,
        *,
        events: str = "",
        host: str | None = None,
        host_clock: HostClock = MONOTONIC,
        config_file: str = "",
    ) -> None:
        if config_file:
            # liblsl reads its configuration once, at its first use in the process: before
            # the first stream is made, here.
            try:
                with open(config_file, encoding="utf-8") as file:
                    file.read(1)
            except (OSError, UnicodeDecodeError) as why:
                raise ConfigError(
                    f"lsl.config_file = {config_file!r}: cannot be read ({why}); it is an "
                    "lsl_api.cfg (docs/security.md)"
                ) from None
            os.environ[CONFIG_VARIABLE] = config_file
        try:
            import pylsl  # type: ignore[import-untyped]
        except ImportError:
            raise ConfigError(MISSING_PYLSL) from None
        self._pylsl = pylsl
        # Sampled once, right here: see LslTime.
        self.time = LslTime(clock, pylsl.local_clock() - to_s(host_clock.now_us()))
        host = socket.gethostname() if host is None else host
        self.source_ids = (f"gazed-{host}-gaze", f"gazed-{host}-markers")
        gaze = pylsl.StreamInfo(
            GAZE_STREAM, "Gaze", len(GAZE_CHANNELS), fps, pylsl.cf_double64, self.source_ids[0]
        )
        channels = gaze.desc().append_child("channels")
        for name, unit in GAZE_CHANNELS:
            channel = channels.append_child("channel")
            channel.append_child_value("label", name)
            channel.append_child_value("unit", unit)
        codes = gaze.desc().append_child("aoi_codes")
        for name, code in AOI_CODES.items():
            codes.append_child_value(name, str(code))
        markers = pylsl.StreamInfo(
            MARKER_STREAM, "Markers", 1, pylsl.IRREGULAR_RATE, pylsl.cf_string, self.source_ids[1]
        )
        markers.desc().append_child("channels").append_child("channel").append_child_value(
            "label", "event"
        )
        for info in (gaze, markers):
            # Which daemon this is (its events address): two on one host share the source ids.
            acquisition = info.desc().append_child("acquisition")
            acquisition.append_child_value("manufacturer", "gazed")
            acquisition.append_child_value("events", events)
        self._gaze: Any = pylsl.StreamOutlet(gaze)
        self._markers: Any = pylsl.StreamOutlet(markers)
        log.info(
            "LSL outlets open",
            gaze=GAZE_STREAM,
            markers=MARKER_STREAM,
            source_ids=list(self.source_ids),
            rate_hz=fps,
        )
        log.warning(
            "LSL outlets reachable from the network without authentication: they carry the "
            "gaze, session and participant ids (docs/security.md)",
            outlets=[GAZE_STREAM, MARKER_STREAM],
            config_file=os.environ.get(CONFIG_VARIABLE, ""),
        )

    def on_event(self, event: Event[Any]) -> None:
        """An event as published: a gaze sample, a marker, or nothing (health, calibration)."""
        if self._gaze is None:  # closed: the last events of a shutdown go nowhere
            return
        sample: list[float] | list[str]
        if isinstance(event.payload, Gaze):
            outlet, sample = self._gaze, gaze_sample(event.payload)
        elif event.topic in MARKER_TOPICS:
            outlet, sample = self._markers, [marker(event)]
        else:
            return
        stamp = self.time.of(event.t)
        outlet.push_sample(sample, self._pylsl.local_clock() if stamp is None else stamp)

    def close(self) -> None:
        """Drop the outlets: their streams end and inlets stop receiving."""
        self._gaze = self._markers = None

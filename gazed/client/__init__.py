"""A Python client of a running ``gazed run``: start, mark and stop sessions, run the
calibration check, read the typed events (docs/client.md). Light to import: none of the
daemon's own modules (aiohttp, onnxruntime) come with it."""

from gazed.client.aio import AsyncClient
from gazed.client.blocking import Client
from gazed.client.endpoints import Endpoints, Keys
from gazed.client.replies import Status
from gazed.errors import CommandRefused, DaemonUnavailable, GazedError, WaitTimeout
from gazed.service.bus.events import Event, Topic
from gazed.service.bus.payloads import (
    CalibrationFailed,
    CalibrationFinished,
    CalibrationStarted,
    Gaze,
    Health,
    Mark,
    PageAdvanced,
    PageShown,
    SessionEnded,
    SessionStarted,
    StateChanged,
)

__all__ = [
    "AsyncClient",
    "CalibrationFailed",
    "CalibrationFinished",
    "CalibrationStarted",
    "Client",
    "CommandRefused",
    "DaemonUnavailable",
    "Endpoints",
    "Event",
    "Gaze",
    "GazedError",
    "Health",
    "Keys",
    "Mark",
    "PageAdvanced",
    "PageShown",
    "SessionEnded",
    "SessionStarted",
    "StateChanged",
    "Status",
    "Topic",
    "WaitTimeout",
]

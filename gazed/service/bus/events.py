"""The events' contract: their topics and schema version, and how a message is read
(docs/events.md)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from enum import StrEnum
from typing import Any

import msgpack

SCHEMA_VERSION = 1


class Topic(StrEnum):
    """The events' topics (docs/events.md); on the wire, the value as plain text."""

    SESSION = "session"
    PAGE = "page"
    STATE = "state"
    GAZE = "gaze"
    HEALTH = "health"
    CALIBRATION = "calibration"
    MARK = "mark"


Listener = Callable[[str, Mapping[str, Any]], None]


def decode(frames: list[bytes]) -> tuple[str, dict[str, Any]]:
    """A received ``[topic, payload]`` message; ValueError when it is not one."""
    if len(frames) != 2:
        raise ValueError(f"expected [topic, payload], got {len(frames)} frames")
    try:
        payload = msgpack.unpackb(frames[1], raw=False)
    except (ValueError, msgpack.UnpackException) as why:
        raise ValueError(f"payload is not msgpack: {why}") from None
    if not isinstance(payload, dict):
        raise ValueError("payload is not a map")
    return frames[0].decode("utf-8", "replace"), payload

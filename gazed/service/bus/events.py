"""The events' contract: their topics and schema version, the envelope every event carries,
and how a message's bytes are decoded (docs/events.md). Each topic's own fields, their
builders and the typed reading of a decoded message are :mod:`gazed.service.bus.payloads`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Generic, Protocol, TypeVar

import msgpack

from gazed.service.bus.wire import Spec

SCHEMA_VERSION = 1
"""The events' schema version, every payload's ``v``: fields are only ever added within a
version, and a reader refuses another version's messages."""


class Topic(StrEnum):
    """The events' topics (docs/events.md); on the wire, the value as plain text."""

    SESSION = "session"
    PAGE = "page"
    STATE = "state"
    GAZE = "gaze"
    HEALTH = "health"
    CALIBRATION = "calibration"
    MARK = "mark"


class Payload(Protocol):
    """A topic's own fields (one class per topic and kind, :mod:`gazed.service.bus.payloads`)."""

    @property
    def topic(self) -> Topic:
        """The topic it is published on."""

    def fields(self) -> dict[str, Any]:
        """Its fields as the wire carries them, in their order."""


P_co = TypeVar("P_co", bound=Payload, covariant=True)


@dataclass(frozen=True, slots=True, kw_only=True)
class Event(Generic[P_co]):
    """One event: the envelope the publisher stamps on every message, and its payload."""

    v: int
    """The schema version, :data:`SCHEMA_VERSION`."""
    seq: int
    """The session's event counter, across topics, from 0: a gap means missed events."""
    t: float | None
    """Seconds on the frame clock (the camera's capture time); None before the first frame."""
    session: str
    """The session's id; ``""`` between sessions."""
    payload: P_co
    """The topic's own fields (its class says the topic and the kind)."""
    extra: Mapping[str, Any] = field(default_factory=dict)
    """The fields of a received message that this reader does not know (a newer daemon
    adds fields within a version), as received; empty for an event published here."""

    @property
    def topic(self) -> Topic:
        """The topic it is published on."""
        return self.payload.topic

    def fields(self) -> dict[str, Any]:
        """The msgpack map as sent: the envelope, then the payload's fields, then any extra."""
        envelope = {"v": self.v, "seq": self.seq, "t": self.t, "session": self.session}
        return {**envelope, **self.payload.fields(), **self.extra}


ENVELOPE = tuple(
    Spec(name, name, hint, init=True, omitted=False)
    for name, hint in (("v", int), ("seq", int), ("t", float | None), ("session", str))
)
"""The envelope's fields as the wire has them, first in every payload (:class:`Event`)."""

Listener = Callable[[Event[Any]], None]
"""An in-process listener of the publisher: every event, typed, as it is sent."""


def decode(frames: list[bytes]) -> tuple[str, dict[str, Any]]:
    """A received ``[topic, payload]`` message; ValueError when it is not one (its fields
    are read by :func:`gazed.service.bus.payloads.read`)."""
    if len(frames) != 2:
        raise ValueError(f"expected [topic, payload], got {len(frames)} frames")
    try:
        payload = msgpack.unpackb(frames[1], raw=False)
    except (ValueError, msgpack.UnpackException) as why:
        raise ValueError(f"payload is not msgpack: {why}") from None
    if not isinstance(payload, dict):
        raise ValueError("payload is not a map")
    return frames[0].decode("utf-8", "replace"), payload

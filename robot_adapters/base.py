"""The adapter protocol, the frame type, and the frame gate every adapter uses.

An adapter (:class:`RobotAdapter`) is connected once, streams the newest frames, shows pages,
speaks, reports its health and is closed, never blocking the event loop. Its class describes
it from its settings, without connecting (:class:`Description`), which is all that ``gazed
check`` and the page server learn of it (docs/architecture.md, "To change X, edit Y").
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, TypeVar

import numpy as np
import numpy.typing as npt
import structlog

if TYPE_CHECKING:
    from robot_adapters.settings import RobotSettings

log = structlog.get_logger("gazed.robot")

Image = npt.NDArray[np.uint8]


class AdapterError(ValueError):
    """An adapter that cannot be set up or reached; ``str()`` says what to fix."""


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera frame."""

    image: Image
    """BGR, uint8, height x width x 3."""
    t_capture_s: float
    """Capture time in seconds on the source's own clock."""
    seq: int
    """Sequence number, counting every frame handed on."""


@dataclass(frozen=True, slots=True)
class Health:
    """How the robot connection is doing."""

    connected: bool
    frames_received: int
    """Frames handed on."""
    frames_rejected: int
    """Frames dropped: a bad size or a repeated capture time."""


@dataclass(frozen=True, slots=True)
class Probe:
    """How a check asks whether anything is where the robot is before connecting, to tell
    "nothing answers" from "something that is not the robot answers"."""

    reach: Callable[[], Awaitable[str | None]]
    """None when something accepted a connection; else why nothing did, in one line."""
    step: str
    """What to do when nothing answers."""
    answered: str
    """What a failed connection means once something answered: the start of its line."""


@dataclass(frozen=True, slots=True)
class Description:
    """What an adapter's settings say of it, known without connecting."""

    where: str
    """Where it is, for messages: the robot's address, the camera, the video."""
    fix: str
    """What to check when it does not open or connect."""
    tablet: bool = False
    """Whether a tablet of its own loads the pages (else a browser on this machine shows
    them, and the participant presses there)."""
    tablet_host: str = ""
    """The host the tablet loads pages from, an address or a name (the page server's
    clients by default); empty: not known."""
    probe: Probe | None = None
    """How to check that it is reachable before connecting; None: nothing to ask first."""


PROBE_S = 3.0
"""How long an address has to accept a TCP connection (:func:`tcp_reach`)."""


async def tcp_reach(host: str, port: int) -> str | None:
    """None when something accepts a TCP connection at ``host:port`` within
    :data:`PROBE_S`, else "nothing answers at HOST:PORT (why)"."""
    try:
        _, writer = await asyncio.wait_for(asyncio.open_connection(host, port), PROBE_S)
    except (OSError, TimeoutError) as why:
        timed_out = isinstance(why, TimeoutError)
        because = f"no answer within {PROBE_S:g} s" if timed_out else why.strerror
        return f"nothing answers at {host}:{port} ({because or why})"
    writer.close()
    with contextlib.suppress(OSError):
        await writer.wait_closed()
    return None


_T = TypeVar("_T")


async def retried(call: Callable[[], Awaitable[_T]], delays_s: Sequence[float], what: str) -> _T:
    """``call()``, again after each :class:`AdapterError` (a robot away), waiting
    ``delays_s[k]`` after the k-th failure (the last one from then on); the first failure
    is logged, naming ``what``."""
    failures = 0
    while True:
        try:
            return await call()
        except AdapterError as why:
            if failures == 0:
                log.warning("robot not answering, retrying", call=what, why=str(why))
            await asyncio.sleep(delays_s[min(failures, len(delays_s) - 1)])
            failures += 1


class RobotAdapter(Protocol):
    """A robot (or a stand-in) as the daemon sees it.

    It is connected once, streams frames, shows pages, speaks, reports its health, and is
    closed. Nothing in it blocks the event loop: blocking work runs in worker threads.
    """

    own_clock: bool
    """Whether capture times come from the robot's own clock, which NTP can step."""
    comes_back: bool
    """Whether a robot that cannot be reached may answer later (on WiFi), so connecting is
    retried; a video file or a webcam that fails to open does not."""

    async def connect(self) -> None:
        """Open the connection; raises :class:`AdapterError` when it cannot."""
        ...

    async def close(self) -> None:
        """Release everything; safe to call twice."""
        ...

    def frames(self) -> AsyncIterator[Frame]:
        """The camera's frames, the newest each time (a consumer that falls behind misses
        frames, it never makes them queue); the iteration ends at the end of the source or
        on close."""
        ...

    async def show_page(self, url: str) -> None:
        """Show a page (a URL the tablet can load)."""
        ...

    async def say(self, text: str) -> None:
        """Say a sentence; returns when it has been spoken."""
        ...

    def health(self) -> Health:
        """Connection state and frame counters."""
        ...


class AdapterKind(Protocol):
    """An adapter's class, as :data:`robot_adapters.ADAPTERS` names it."""

    def from_settings(self, settings: RobotSettings) -> RobotAdapter:
        """The adapter the settings describe; raises :class:`AdapterError` when they name
        something that cannot be opened."""
        ...

    def describe(self, settings: RobotSettings) -> Description:
        """What the settings say of the adapter, without opening or connecting anything."""
        ...


class FrameGate:
    """Accepts a source's frames or rejects them (a wrong size or layout, a capture time
    equal to the previous one: a repeat), counting both and logging rejections once per
    burst."""

    def __init__(self, source: str, size: tuple[int, int] | None = None) -> None:
        self._source = source
        self._size = size  # (width, height) expected, or None for any
        self._last_t: float | None = None
        self._burst: str | None = None
        self.received = 0
        self.rejected = 0

    def check(self, image: npt.NDArray[np.generic], t_capture_s: float) -> str | None:
        """None when the frame is good, else why it was rejected."""
        why = None
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            why = f"not a BGR uint8 image: {image.dtype} {list(image.shape)}"
        elif self._size is not None and (image.shape[1], image.shape[0]) != self._size:
            why = (
                f"size {image.shape[1]}x{image.shape[0]}, expected {self._size[0]}x{self._size[1]}"
            )
        elif self._last_t is not None and t_capture_s == self._last_t:
            why = "repeated capture time"
        if why is None:
            self._last_t = t_capture_s
            self.received += 1
            self._burst = None
            return None
        self.reject(why)
        return why

    def reject(self, why: str) -> None:
        """Count a frame that could not even be decoded (or failed a check), logging once
        per burst of the same problem."""
        self.rejected += 1
        if self._burst != why:
            log.warning("frame rejected", source=self._source, reason=why, rejected=self.rejected)
            self._burst = why

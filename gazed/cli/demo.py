"""``gazed demo``: the mock robot, the daemon and a simulated participant, in closed loop.

The mock robot is a real NAOqi server on loopback and the daemon talks to it through the
Pepper adapter, exactly as to a robot. The participant watches the mock's tablet: they
start reading when the robot actually shows a page (``showWebview``) and look at the robot
while it speaks; for every frame the scripted estimator answers where they look at that
frame's capture time. With a model file the real vision path runs instead, on the mock
robot's video.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Any, TextIO
from urllib.parse import parse_qs, urlsplit

import numpy as np

from gazed.config import Config
from gazed.core.timebase import to_us
from gazed.study.participant import Participant, Profile, Scene
from gazed.vision.estimator import GazeEstimate, Image

SYNTHETIC_FRAMES = 10


class ParticipantEstimator:
    """A scripted estimator: a simulated participant's raw model angles at a capture time."""

    provider = "simulated participant (no model)"

    def __init__(self, participant: Participant) -> None:
        self._participant = participant
        self._lock = threading.Lock()  # the tablet's news arrive on qi's threads

    def estimate(self, image_bgr: Image, t_capture_s: float) -> GazeEstimate:
        """Where the participant looks at ``t_capture_s``."""
        with self._lock:
            yaw, pitch = self._participant.gaze(to_us(t_capture_s))
        return GazeEstimate(yaw, pitch, timings_ms={"model": 0.0})

    def robot_did(self, call: Mapping[str, Any]) -> None:
        """The mock robot's call log: a page appeared, or the robot started speaking."""
        method = call.get("method")
        with self._lock:
            if method == "showWebview":
                page = page_of(str(call["args"][0]))
                if page is not None:
                    self._participant.page_shown(page, to_us(float(call["t"])))
            elif method == "say":
                self._participant.page_ended()


def page_of(url: str) -> int | None:
    """The page number of a URL the daemon showed (``...?page=K`` or ``/wrap/K``)."""
    parts = urlsplit(url)
    numbers = parse_qs(parts.query).get("page", [])
    if numbers and numbers[0].isdigit():
        return int(numbers[0])
    tail = parts.path.rstrip("/").rsplit("/", 1)[-1]
    return int(tail) if parts.path.startswith("/wrap/") and tail.isdigit() else None


def participant_for(config: Config, *, seed: int, reading_s: float) -> ParticipantEstimator:
    """The demo's reader, in the configuration's scene."""
    profile = Profile(reading_s=reading_s, reading_sd_s=min(1.5, reading_s / 3))
    return ParticipantEstimator(Participant(profile, Scene.from_config(config), seed))


def synthetic_frames(width: int = 640, height: int = 480) -> list[Image]:
    """Camera frames for the mock robot when there is no video (the scripted estimator
    does not look at them)."""
    frames: list[Image] = []
    ramp = np.linspace(40, 200, width, dtype=np.float32)
    for i in range(SYNTHETIC_FRAMES):
        grey = np.clip(ramp + 4 * i, 0, 255).astype(np.uint8)
        frames.append(
            np.ascontiguousarray(np.broadcast_to(grey[None, :, None], (height, width, 3)))
        )
    return frames


class Timeline:
    """Prints the session as it happens: pages shown, state changes, advances."""

    def __init__(self, out: TextIO) -> None:
        self._out = out
        self._start: float | None = None

    def __call__(self, topic: str, payload: Mapping[str, Any]) -> None:
        """An event listener (see :meth:`gazed.service.events.EventPublisher.listen`)."""
        t = payload.get("t")
        if topic not in {"page", "state", "session"}:
            return
        if topic == "session" and payload.get("event") == "started":
            self._out.write(f"session {payload['session']}: {payload.get('pages')} pages\n")
            self._out.flush()
            return
        if t is None:
            return
        if self._start is None:
            self._start = float(t)
        at = f"{float(t) - self._start:7.2f} s"
        if topic == "page":
            what = f"page {payload['page']} {payload['event']}"
            if payload.get("reason"):
                what += f" by {payload['reason']}"
        elif topic == "state":
            what = f"page {payload['page']}: {payload['from']} -> {payload['to']}"
        else:
            what = f"session {payload.get('event')} ({payload.get('reason')})"
        self._out.write(f"{at}  {what}\n")
        self._out.flush()

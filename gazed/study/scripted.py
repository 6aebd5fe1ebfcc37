"""A scripted estimator: a simulated participant answers where they look, for the demo.

The participant follows the mock robot's call log (:meth:`ParticipantEstimator.robot_did`):
they read each page the robot shows, look at the robot while it speaks, and in the
calibration check look where the robot asks (docs/calibration.md); for every frame the
estimator answers where they look at that frame's capture time.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Any
from urllib.parse import parse_qs, urlsplit

from gazed.config import Config
from gazed.core.timebase import to_us
from gazed.study.participant import Participant, Profile, Scene
from gazed.vision.estimator import GazeEstimate, Image

LOOK_STEP_S = 0.05
"""The resolution of :meth:`ParticipantEstimator.looked_s`."""
MAX_LOOK_WAIT_S = 60.0
"""How far past the end of reading :meth:`ParticipantEstimator.looked_s` looks for a look."""


class ParticipantEstimator:
    """A scripted estimator: a simulated participant's raw model angles at a capture time."""

    provider = "simulated participant (no model)"

    def __init__(
        self, participant: Participant, *, face_say: str = "", tablet_say: str = ""
    ) -> None:
        self._participant = participant
        self._face_say = face_say
        self._tablet_say = tablet_say
        self._lock = threading.Lock()  # the tablet's news arrive on qi's threads

    def looked_s(self, page: int, look_s: float) -> float | None:
        """When the participant, done reading ``page``, has looked at the robot's face for
        ``look_s`` without a break (a glance elsewhere starts the look over): seconds, the
        mock robot's clock; None before the page was shown. Asked while ``page`` is the
        page on the tablet, whose reading plan it follows."""
        with self._lock:
            participant = self._participant
            finished = participant.finished_us.get(page)
            if finished is None:
                return None
            face, step, look = participant.scene.face.centre, to_us(LOOK_STEP_S), to_us(look_s)
            since = finished
            for t in range(finished, finished + to_us(MAX_LOOK_WAIT_S), step):
                if participant.target(t) != face:
                    since = t + step
                elif t + step - since >= look:
                    return (t + step) / 1e6
            return (finished + look) / 1e6  # a reader who never looks back: as if they had

    def estimate(self, image_bgr: Image, t_capture_s: float) -> GazeEstimate:
        """Where the participant looks at ``t_capture_s``."""
        with self._lock:
            yaw, pitch = self._participant.gaze(to_us(t_capture_s))
        return GazeEstimate(yaw, pitch, timings_ms={"model": 0.0})

    def robot_did(self, call: Mapping[str, Any]) -> None:
        """The mock robot's call log: a page appeared, or the robot started speaking.

        The participant starts reading when the robot actually shows a page
        (``showWebview``), and looks at the robot while it speaks. In the calibration check
        they do as asked: at the robot's eyes from its first sentence
        (``calibration.face_say``), at the middle of the tablet once it shows a page that is
        none of the scenario's (the check's dot), until the robot says anything else."""
        method = call.get("method")
        participant = self._participant
        scene = participant.scene
        with self._lock:
            if method == "showWebview":
                page = page_of(str(call["args"][0]))
                if page is None:  # the calibration check's dot
                    participant.fixate(scene.tablet.centre)
                else:
                    participant.fixate(None)
                    participant.page_shown(page, to_us(float(call["t"])))
            elif method == "say":
                text = str(call["args"][0])
                if self._face_say and text == self._face_say:
                    participant.fixate(scene.face.centre)
                elif not (self._tablet_say and text == self._tablet_say):
                    participant.fixate(None)
                    participant.page_ended()


def page_of(url: str) -> int | None:
    """The page number of a URL the daemon showed (``/<key>/scenario/...?page=K`` or
    ``/<key>/wrap/K``)."""
    parts = urlsplit(url)
    numbers = parse_qs(parts.query).get("page", [])
    if numbers and numbers[0].isdigit():
        return int(numbers[0])
    segments = parts.path.strip("/").split("/")
    wrapped = len(segments) == 3 and segments[1] == "wrap" and segments[2].isdigit()
    return int(segments[2]) if wrapped else None


def participant_for(config: Config, *, seed: int, reading_s: float) -> ParticipantEstimator:
    """The demo's reader, in the configuration's scene, who knows the calibration check's
    sentences."""
    profile = Profile(reading_s=reading_s, reading_sd_s=min(1.5, reading_s / 3))
    check = config.calibration
    return ParticipantEstimator(
        Participant(profile, Scene.from_config(config), seed),
        face_say=check.face_say,
        tablet_say=check.tablet_say,
    )

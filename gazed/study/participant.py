"""A synthetic participant: where a reader of the robot's pages looks at any moment.

Usable in closed loop: told when each page is shown (and when the robot speaks), it says
for any time which raw model angles a gaze estimator would report; deterministic for a
seed. docs/simulation.md, "One participant", says how it reads.
"""

from __future__ import annotations

import bisect
import math
import random
from dataclasses import dataclass
from enum import StrEnum

from gazed.config import Config
from gazed.core.aoi import Rect
from gazed.core.geometry import PlanePose, Vec3, gaze_angles
from gazed.core.timebase import to_us

TEXT_LINES = 6
GLANCE_S = 0.4
MAX_DURATION_S = 600.0
MAX_GLANCE_RATE_HZ = 2.0
MAX_ANGLE_DEG = 90.0


@dataclass(frozen=True, slots=True)
class Profile:
    """How one participant reads and how well the gaze model sees them."""

    reading_s: float = 5.0
    """Mean reading time of a page, seconds."""
    reading_sd_s: float = 1.5
    """Spread of the reading time between pages."""
    reaction_s: float = 0.3
    """From a page appearing to the eyes reaching the tablet."""
    lookback_s: float = 2.0
    """How long a look back at the robot's face lasts."""
    reread_s: float = 1.5
    """If the page stays after a look back, how long they read on before looking back again."""
    noise_deg: float = 7.5
    """Standard deviation of the model's per-frame error in each angle, degrees."""
    bias_yaw_deg: float = 0.0
    """Constant yaw error of the model for this person, degrees."""
    bias_pitch_deg: float = 0.0
    """Constant pitch error of the model for this person, degrees."""
    glance_rate_hz: float = 0.1
    """Short glances elsewhere while reading, per second."""
    never_looks_back: bool = False
    """A reader who never signals with a look at the face (the paper's 'rare gaze shift')."""
    lookback_share: float = 1.0
    """Share of pages on which the reader looks back when done; on the others they read on
    until the page changes (a reader who seldom looks back)."""
    speech_tablet: float = 0.0
    """Share of the robot's speeches during which the participant keeps reading the tablet
    instead of looking at the robot's face."""
    speech_away: float = 0.0
    """Share of the robot's speeches during which the participant looks away, elsewhere."""
    elsewhere_share: float = 0.0
    """Share of pages on which the participant, part-way through reading, turns to someone
    else in the room and holds that look until the page changes (it times out)."""

    def __post_init__(self) -> None:
        for name in ("reading_s", "reaction_s", "lookback_s", "reread_s", "reading_sd_s"):
            low = 0.0 if name == "reading_sd_s" else 0.001
            if not low <= getattr(self, name) <= MAX_DURATION_S:
                raise ValueError(f"participant {name} must be in [{low:g}, {MAX_DURATION_S:g}] s")
        if not 0 <= self.glance_rate_hz <= MAX_GLANCE_RATE_HZ:
            raise ValueError(f"participant glance_rate_hz must be in [0, {MAX_GLANCE_RATE_HZ:g}]")
        for name in ("noise_deg", "bias_yaw_deg", "bias_pitch_deg"):
            value = getattr(self, name)
            low = 0.0 if name == "noise_deg" else -MAX_ANGLE_DEG
            if not low <= value <= MAX_ANGLE_DEG:  # also rejects nan
                raise ValueError(f"participant {name} must be in [{low:g}, {MAX_ANGLE_DEG:g}]")
        for name in ("lookback_share", "speech_tablet", "speech_away", "elsewhere_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"participant {name} must be in [0, 1]")
        if self.speech_tablet + self.speech_away > 1.0:
            raise ValueError("participant speech_tablet + speech_away must be at most 1")


@dataclass(frozen=True, slots=True)
class Scene:
    """The geometry the participant looks into, and the model's sign convention."""

    eye_m: Vec3
    pose: PlanePose
    tablet: Rect
    face: Rect
    yaw_sign: int = 1
    pitch_sign: int = 1

    @classmethod
    def from_config(cls, config: Config) -> Scene:
        """The scene of a configuration (the fixed eye position)."""
        return cls(
            config.geometry.eye_position_m,
            config.geometry.pose(),
            config.aoi.tablet,
            config.aoi.face,
            config.gaze.yaw_sign,
            config.gaze.pitch_sign,
        )


@dataclass(frozen=True, slots=True)
class _PagePlan:
    shown_us: int
    reading_us: int
    glances_us: tuple[int, ...]
    elsewhere: tuple[float, float]
    looks_back: bool
    turns_away_us: int | None
    """Time after the show from which the reader looks at someone else until the page
    changes; None on a page read as usual."""
    someone: tuple[float, float]
    """Where that other person is, a point of the robot's plane (metres)."""


class Listening(StrEnum):
    """Where a participant looks during one of the robot's speeches."""

    FACE = "face"
    TABLET = "tablet"
    AWAY = "away"


@dataclass(frozen=True, slots=True)
class _Speech:
    start_us: int
    end_us: int
    listening: Listening
    away: tuple[float, float]


class Participant:
    """One simulated reader; call :meth:`page_shown` as pages appear, :meth:`gaze` per frame."""

    def __init__(self, profile: Profile, scene: Scene, seed: int) -> None:
        self.profile = profile
        self.scene = scene
        self.seed = seed
        self._plan: _PagePlan | None = None
        self._fixation: tuple[float, float] | None = None
        self._speeches: list[_Speech] = []
        self._speech_starts: list[int] = []
        self.finished_us: dict[int, int] = {}
        """Page -> when the participant finished reading it: the ground truth."""

    def page_shown(self, page: int, t_us: int) -> None:
        """A new page appeared at ``t_us``: draw how this page will be read."""
        p = self.profile
        # bandit B311: a seeded simulation's draws, not a secret.
        rng = random.Random(f"gazed-participant/{self.seed}/page/{page}")  # nosec B311
        reading_s = max(1.0, rng.gauss(p.reading_s, p.reading_sd_s))
        # Glances are planned over the longest a page can stay on screen in practice.
        horizon_s = reading_s + 60.0
        glances: list[int] = []
        t = 0.0
        while p.glance_rate_hz > 0:
            t += rng.expovariate(p.glance_rate_hz)
            if t > horizon_s:
                break
            glances.append(to_us(p.reaction_s + t))
        side = 1.0 if rng.random() < 0.5 else -1.0
        # A stream of its own, so that the default profile draws exactly what it always did.
        looks_back = (
            # bandit B311: a seeded simulation's draws, not a secret.
            random.Random(f"gazed-participant/{self.seed}/lookback/{page}").random()  # nosec B311
            < p.lookback_share
        )
        turns_away_us, someone = self._someone_else(page, reading_s)
        self._plan = _PagePlan(
            t_us,
            to_us(reading_s),
            tuple(glances),
            (0.6 * side, 0.1),
            looks_back,
            turns_away_us,
            someone,
        )
        self.finished_us[page] = t_us + to_us(p.reaction_s) + to_us(reading_s)

    def _someone_else(self, page: int, reading_s: float) -> tuple[int | None, tuple[float, float]]:
        """Whether this page is one the reader abandons for someone else in the room: when
        they turn (after reading a share of the page) and where that person is. A stream of
        its own, so that a profile without it draws exactly what it always did."""
        if self.profile.elsewhere_share <= 0.0:
            return None, (0.0, 0.0)
        # bandit B311: a seeded simulation's draws, not a secret.
        rng = random.Random(f"gazed-participant/{self.seed}/elsewhere/{page}")  # nosec B311
        if rng.random() >= self.profile.elsewhere_share:
            return None, (0.0, 0.0)
        after_s = self.profile.reaction_s + rng.uniform(0.0, 0.5) * reading_s
        # Someone seated or standing beside the robot, their face about the robot's height.
        side = 1.0 if rng.random() < 0.5 else -1.0
        return to_us(after_s), (side * rng.uniform(0.35, 0.8), rng.uniform(-0.1, 0.1))

    def page_ended(self) -> None:
        """The page advanced: look at the robot while it speaks."""
        self._plan = None

    def robot_speaks(self, start_us: int, end_us: int) -> Listening:
        """The robot speaks during ``[start_us, end_us)`` (between pages, in time order):
        draw where this participant looks meanwhile, and return it."""
        p = self.profile
        # bandit B311: a seeded simulation's draws, not a secret.
        rng = random.Random(f"gazed-participant/{self.seed}/speech/{len(self._speeches)}")  # nosec B311
        draw = rng.random()
        listening = Listening.FACE
        if draw < p.speech_tablet:
            listening = Listening.TABLET
        elif draw < p.speech_tablet + p.speech_away:
            listening = Listening.AWAY
        side = 1.0 if rng.random() < 0.5 else -1.0
        self._speeches.append(_Speech(start_us, end_us, listening, (0.6 * side, 0.1)))
        self._speech_starts.append(start_us)
        return listening

    def fixate(self, point: tuple[float, float] | None) -> None:
        """Look at the plane point ``(x, y)`` until told otherwise (the calibration check's
        targets); ``None`` goes back to reading and listening as before."""
        self._fixation = point

    def target(self, t_us: int) -> tuple[float, float]:
        """The plane point the participant looks at, at ``t_us``."""
        if self._fixation is not None:
            return self._fixation
        plan, p, scene = self._plan, self.profile, self.scene
        face = scene.face.centre
        if plan is None:
            return self._listening(t_us, face)
        since_us = t_us - plan.shown_us
        reaction_us = to_us(p.reaction_s)
        if since_us < reaction_us:
            return face
        if plan.turns_away_us is not None and since_us >= plan.turns_away_us:
            return plan.someone
        latest = bisect.bisect_right(plan.glances_us, since_us) - 1
        if latest >= 0 and since_us < plan.glances_us[latest] + to_us(GLANCE_S):
            return plan.elsewhere
        reading_us = since_us - reaction_us
        if reading_us < plan.reading_us:
            return _reading_point(scene.tablet, reading_us / plan.reading_us)
        if p.never_looks_back or not plan.looks_back:
            return _reading_point(scene.tablet, (reading_us / plan.reading_us) % 1.0)
        # Done: look back, then read on and look back again while the page stays.
        after_us = reading_us - plan.reading_us
        lookback_us, reread_us = to_us(p.lookback_s), to_us(p.reread_s)
        phase_us = after_us % (lookback_us + reread_us)
        if phase_us < lookback_us:
            return face
        return _reading_point(scene.tablet, (phase_us - lookback_us) / reread_us)

    def _listening(self, t_us: int, face: tuple[float, float]) -> tuple[float, float]:
        """Between pages: the face, unless a speech under way is heard elsewhere."""
        index = bisect.bisect_right(self._speech_starts, t_us) - 1
        if index < 0:
            return face
        speech = self._speeches[index]
        if t_us >= speech.end_us or speech.listening is Listening.FACE:
            return face
        if speech.listening is Listening.AWAY:
            return speech.away
        progress = (t_us - speech.start_us) / (speech.end_us - speech.start_us)
        return _reading_point(self.scene.tablet, progress)

    def gaze(self, t_us: int) -> tuple[float, float]:
        """The raw (yaw, pitch) degrees the model reports at ``t_us``, noise and bias included."""
        scene, p = self.scene, self.profile
        x, y = self.target(t_us)
        point = scene.pose.to_camera(x, y)
        eye = scene.eye_m
        yaw, pitch = gaze_angles((point[0] - eye[0], point[1] - eye[1], point[2] - eye[2]))
        # bandit B311: a seeded simulation's draws, not a secret.
        rng = random.Random(f"gazed-participant/{self.seed}/frame/{t_us}")  # nosec B311
        yaw_deg = math.degrees(yaw) + p.bias_yaw_deg + rng.gauss(0.0, p.noise_deg)
        pitch_deg = math.degrees(pitch) + p.bias_pitch_deg + rng.gauss(0.0, p.noise_deg)
        return _wrap(yaw_deg) * scene.yaw_sign, _wrap(pitch_deg) * scene.pitch_sign


def _reading_point(tablet: Rect, progress: float) -> tuple[float, float]:
    """Lines of text across the inner part of the tablet, read left to right, top to bottom."""
    line = min(int(progress * TEXT_LINES), TEXT_LINES - 1)
    along = progress * TEXT_LINES - line
    width, height = tablet.x_max - tablet.x_min, tablet.y_max - tablet.y_min
    # The participant's left is the image's right (+x): a reader sweeps from +x to -x.
    x = tablet.x_max - width * (0.15 + 0.7 * along)
    y = tablet.y_min + height * (0.2 + 0.6 * (line + 0.5) / TEXT_LINES)
    return x, y


def _wrap(angle_deg: float) -> float:
    return (angle_deg + 180.0) % 360.0 - 180.0

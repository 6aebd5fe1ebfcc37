"""Synthetic sessions: a simulated participant in closed loop with the core (``gazed simulate``).

The camera samples the participant; every frame goes through the same core as a replay,
and the pages the core shows are the ones the participant reads, so that a replay of the
session shows the same pages at the same times. docs/simulation.md, "One participant",
says the rest (the camera's knobs, the robot's speech).
"""

from __future__ import annotations

import random
from dataclasses import dataclass

from gazed.config import Config
from gazed.config.builders import calibrator, gaze_mapper, offline_scenario
from gazed.core.adaptive import AnchorKind
from gazed.core.labels import GazeMapper, LabelledSample
from gazed.core.pages import Event, Mode, OfflineScenario, PageAdvanced, PageShown
from gazed.core.timebase import to_us
from gazed.errors import ConfigError
from gazed.record.offline import CheckAnchors, OfflineSession
from gazed.record.trace import AngleRow
from gazed.study.participant import Participant, Profile, Scene

MAX_RATE_HZ = 1000.0
MAX_SPEECH_S = 60.0


@dataclass(frozen=True, slots=True)
class Camera:
    """How frames are taken."""

    rate_hz: float = 10.0
    """Nominal frame rate, at most 1000 Hz."""
    jitter_ms: float = 0.0
    """Standard deviation of the capture time around the nominal one, milliseconds."""
    drop: float = 0.0
    """Probability that a frame is lost on the way (no row at all)."""
    face_loss: float = 0.0
    """Probability, per frame, that a burst without a detected face starts."""
    face_loss_s: float = 0.5
    """Length of one burst without a face, seconds."""

    def __post_init__(self) -> None:
        if not 0 < self.rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"camera rate_hz must be in (0, {MAX_RATE_HZ:g}]")
        if not (0 <= self.jitter_ms <= 1000 and 0 <= self.face_loss_s <= 60):
            raise ValueError("camera jitter_ms must be in [0, 1000] and face_loss_s in [0, 60]")
        if not (0.0 <= self.drop < 1.0 and 0.0 <= self.face_loss <= 1.0):
            raise ValueError("camera drop must be in [0, 1) and face_loss in [0, 1]")


def simulate_session(
    config: Config,
    *,
    profile: Profile | None = None,
    camera: Camera | None = None,
    seed: int = 0,
    pages: int = 7,
    tail_s: float = 1.0,
    condition: Mode = Mode.GAZE,
    press_delay_s: float = 1.5,
    speech_s: float = 0.0,
    check: bool = False,
) -> OfflineSession:
    """One participant's session, run in closed loop; ends ``tail_s`` after the last page.

    In the ``button`` condition (the paper's control) there is no timeout: the participant
    finishes a page, looks back at the robot as readers do, and presses the tablet's button
    ``press_delay_s`` after finishing; the detector runs in shadow. ``speech_s > 0``: the
    robot speaks that long before every page, which replaces ``scenario.transition_s``.
    ``check``: the calibration check comes first (``[calibration]`` settle and collect at
    the robot's eyes, then at the tablet's dot); the session starts from its anchors."""
    if not 0.0 <= speech_s <= MAX_SPEECH_S:  # also rejects nan
        raise ValueError(f"speech_s must be in [0, {MAX_SPEECH_S:g}] s")
    profile = profile or Profile()
    camera = camera or Camera()
    participant = Participant(profile, Scene.from_config(config), seed)
    offsets = calibrator(config)
    mapper = gaze_mapper(config, offsets)
    if mapper.needs_eye:
        raise ConfigError(
            'geometry.eye = "face": simulate places the eyes at geometry.eye_position_m; '
            'use geometry.eye = "fixed"'
        )
    timeout_us = to_us(config.scenario.timeout_s)
    speech_us = to_us(speech_s)
    transition_us = speech_us if speech_us else to_us(config.scenario.transition_s)
    # bandit B311: a seeded simulation's draws, not a secret.
    rng = random.Random(f"gazed-camera/{seed}")  # nosec B311
    period_us = to_us(1.0 / camera.rate_hz)
    press_us = to_us(press_delay_s)
    button = condition is Mode.BUTTON
    # A safe upper bound: every page times out (button: the longest reading is drawn below
    # mean + 6 sd).
    page_us = timeout_us
    if button:
        page_us = (
            to_us(profile.reaction_s + profile.reading_s + 6 * profile.reading_sd_s) + press_us
        )
    limit_us = speech_us + pages * (page_us + transition_us) + to_us(tail_s) + 2 * period_us
    end_us: int | None = None
    face_lost_until_us = -1
    check_end_us, anchors = 0, None
    if check:
        check_end_us, anchors = _run_check(config, participant, mapper, camera=camera, seed=seed)
    rows: list[AngleRow] = []
    events: list[Event] = []
    samples: list[tuple[LabelledSample, int | None]] = []
    says: list[tuple[int, int]] = []
    scenario: OfflineScenario | None = None

    def speak(start_us: int) -> None:
        """The robot speaks from ``start_us``: the calibrator and the participant hear of it
        now, before the page after it is shown."""
        end = start_us + speech_us
        says.append((start_us, end))
        if offsets is not None:
            offsets.say(start_us, end)
        participant.robot_speaks(start_us, end)

    def tell(batch: list[Event]) -> None:
        for event in batch:
            events.append(event)
            if isinstance(event, PageShown):
                participant.page_shown(event.page, event.t_us)
            elif isinstance(event, PageAdvanced):
                participant.page_ended()
                if speech_us and event.page < pages:
                    speak(event.t_us)

    def step(scenario: OfflineScenario, t_us: int) -> None:
        """Every timeout and page show due by ``t_us``; with speech one at a time, so that
        the speech an advance starts is told before the page after it is shown."""
        sequence = scenario.sequence
        while True:
            bound = t_us
            watchdog = sequence.watchdog
            if speech_us and watchdog is not None and watchdog.expired(t_us):
                assert watchdog.deadline_us is not None
                bound = watchdog.deadline_us
            elif speech_us and watchdog is None and not sequence.finished:
                bound = min(t_us, says[-1][1])
            tell(scenario.catch_up(bound))
            if bound == t_us:
                return

    def catch_up(scenario: OfflineScenario, t_us: int) -> None:
        step(scenario, t_us)
        sequence = scenario.sequence
        # Button: every press due by now (a press at a frame's time comes before it).
        while button and sequence.active:
            press = participant.finished_us[sequence.page] + press_us
            if press > t_us:
                break
            tell([scenario.press(press)])
            step(scenario, t_us)

    previous_us = check_end_us
    for frame in range(limit_us // period_us + 1):
        nominal_us = check_end_us + frame * period_us
        if end_us is not None and nominal_us > end_us:
            break
        t_us = max(previous_us, nominal_us + round(rng.gauss(0.0, camera.jitter_ms * 1e3)))
        lost = rng.random() < camera.drop
        if face_lost_until_us < t_us and rng.random() < camera.face_loss:
            face_lost_until_us = t_us + to_us(camera.face_loss_s)
        if lost:
            continue
        previous_us = t_us
        if scenario is None:  # page 1 appears with the first frame (or its speech's end)
            if speech_us:
                speak(t_us)
            scenario = offline_scenario(
                config,
                pages,
                [transition_us] * (pages - 1),
                t_us + speech_us,
                mode=condition,
                calibrator=offsets,
            )
        catch_up(scenario, t_us)
        if t_us <= face_lost_until_us:
            row = AngleRow(t_us, None, None)
        else:
            yaw, pitch = participant.gaze(t_us)
            row = AngleRow(t_us, round(yaw, 4), round(pitch, 4))
        rows.append(row)
        # The core sees the frame exactly as a replay will read it back from the trace.
        sample = mapper(t_us, row.yaw_deg, row.pitch_deg)
        counted = scenario.sequence.page if scenario.sequence.counts(t_us, sample.aoi) else None
        samples.append((sample, counted))
        tell(scenario.sample(t_us, sample.aoi))
        if end_us is None and scenario.sequence.finished:
            end_us = t_us + to_us(tail_s)
    if scenario is not None:
        catch_up(scenario, rows[-1].t_us)
    return OfflineSession(rows, events, dict(participant.finished_us), samples, says, anchors)


def _run_check(
    config: Config, participant: Participant, mapper: GazeMapper, *, camera: Camera, seed: int
) -> tuple[int, CheckAnchors]:
    """The calibration check before the session, from time 0: the participant looks at the
    face's and then the tablet's middle, each for ``settle_s + collect_s``; the frames with
    gaze of each collect window are that target's anchors, given to ``mapper``. Returns
    when the check ends, and its anchors."""
    anchors = CheckAnchors()
    check = config.calibration
    settle_us, collect_us = to_us(check.settle_s), to_us(check.collect_s)
    # bandit B311: a seeded simulation's draws, not a secret.
    rng = random.Random(f"gazed-check/{seed}")  # nosec B311
    period_us = to_us(1.0 / camera.rate_hz)
    scene = participant.scene
    start_us = 0
    for kind, rect, rows in (
        (AnchorKind.FACE, scene.face, anchors.face),
        (AnchorKind.TABLET, scene.tablet, anchors.tablet),
    ):
        participant.fixate(rect.centre)
        window = range(start_us + settle_us, start_us + settle_us + collect_us, period_us)
        for nominal_us in window:
            t_us = nominal_us + round(rng.gauss(0.0, camera.jitter_ms * 1e3))
            if rng.random() < camera.drop or rng.random() < camera.face_loss:
                continue
            yaw, pitch = participant.gaze(t_us)
            yaw, pitch = round(yaw, 4), round(pitch, 4)
            rows.append((yaw, pitch, None))
            mapper.anchor(kind, yaw, pitch, None)
        start_us += settle_us + collect_us
    participant.fixate(None)
    return start_us, anchors

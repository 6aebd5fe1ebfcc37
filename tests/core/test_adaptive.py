"""The adaptive detector's offset estimate (algorithm.md, 11), on anchors made to order."""

from __future__ import annotations

import math
import random

import pytest

from gazed.config import load_config
from gazed.config.builders import calibrator, gaze_mapper
from gazed.core.adaptive import AdaptiveParams, AnchorKind, OffsetCalibrator, Targets
from gazed.core.geometry import gaze_angles

EYE = (0.0, -0.15, 1.0)
TARGETS = Targets(face_m=(0.0, -0.015, 0.0), tablet_m=(0.0, 0.275, 0.0))
S = 1_000_000


def look(point: tuple[float, float, float]) -> tuple[float, float]:
    yaw, pitch = gaze_angles(tuple(p - e for p, e in zip(point, EYE, strict=True)))  # type: ignore[arg-type]
    return math.degrees(yaw), math.degrees(pitch)


FACE, TABLET = look(TARGETS.face_m), look(TARGETS.tablet_m)
ELSEWHERE = (FACE[0] + 40.0, FACE[1] + 40.0)


class Session:
    """Drives a calibrator as a live session would: speech, a page, frames at 10 Hz."""

    def __init__(self, bias: tuple[float, float], seed: int = 0, **params: float) -> None:
        self.calibrator = OffsetCalibrator(AdaptiveParams(**params), TARGETS, EYE)  # type: ignore[arg-type]
        self.bias = bias
        self.t_us = 0
        self.rng = random.Random(seed)

    def frames(self, seconds: float, where: tuple[float, float], noise: float = 3.0) -> None:
        for _ in range(round(seconds * 10)):
            yaw = where[0] + self.bias[0] + self.rng.gauss(0.0, noise)
            pitch = where[1] + self.bias[1] + self.rng.gauss(0.0, noise)
            self.calibrator.before(self.t_us)
            self.calibrator.observe(self.t_us, yaw, pitch, EYE)
            self.t_us += 100_000

    def speech(self, seconds: float, where: tuple[float, float] = FACE) -> None:
        start = self.t_us
        self.frames(seconds, where)
        self.calibrator.say(start, self.t_us)

    def page(self, reading: tuple[float, float] = TABLET, seconds: float = 4.0) -> None:
        self.calibrator.shown(self.t_us)
        self.frames(seconds, reading)
        self.calibrator.finished(self.t_us)

    def offset(self) -> tuple[float, float]:
        """The estimate made at the next page show (the correction is this less its dead
        zone)."""
        self.calibrator.shown(self.t_us)
        self.calibrator.before(self.t_us)
        return self.calibrator.estimate_deg


def test_without_anchors_it_knows_nothing_and_corrects_nothing() -> None:
    session = Session((5.0, -10.0))
    session.frames(3.0, TABLET)  # frames before any page or speech anchor nothing
    assert session.offset() == (0.0, 0.0)
    assert session.calibrator.updates == 0


@pytest.mark.parametrize("bias", [(0.0, 0.0), (4.0, -12.0), (-6.0, 9.0), (0.0, -16.0)])
def test_speech_and_pages_recover_the_participants_offset(bias: tuple[float, float]) -> None:
    session = Session(bias)
    for _ in range(3):
        session.speech(2.5)
        session.page()
    yaw, pitch = session.offset()
    assert abs(yaw - bias[0]) < 1.5
    assert abs(pitch - bias[1]) < 1.5


def test_pages_alone_recover_a_moderate_offset() -> None:
    session = Session((3.0, -8.0))
    for _ in range(3):
        session.page()
    yaw, pitch = session.offset()
    assert abs(yaw - 3.0) < 1.5
    assert abs(pitch + 8.0) < 1.5


def test_a_reader_who_reads_on_while_the_robot_speaks_does_not_pull_the_offset() -> None:
    session = Session((2.0, -10.0))
    for _ in range(4):
        session.speech(2.5, TABLET)  # eyes on the tablet all through the speech
        session.page()
    yaw, pitch = session.offset()
    assert abs(yaw - 2.0) < 1.5
    assert abs(pitch + 10.0) < 1.5


def test_one_cluster_is_explained_by_the_smaller_offset() -> None:
    # Someone who looks at the robot's face during speech and page alike: the face at zero
    # offset, or the tablet seen 15 degrees too high; the smaller wins.
    session = Session((0.0, 0.0))
    for _ in range(3):
        session.speech(2.5, FACE)
        session.page(FACE)
    yaw, pitch = session.offset()
    assert abs(yaw) < 1.5
    assert abs(pitch) < 1.5


def test_a_steady_look_elsewhere_is_never_taken_for_a_target() -> None:
    # A reader who looks away from the tablet on every page, and at the robot while it
    # speaks: the look away is neither target.
    session = Session((0.0, 0.0))
    for _ in range(3):
        session.speech(2.5)
        session.page(ELSEWHERE)
    assert session.offset() == pytest.approx((0.0, 0.0), abs=1.0)


SOMEONE = (FACE[0] + 30.0, FACE[1])
"""Someone seated beside the robot: neither target."""


def _someone_after_two_readings(speech: bool, look_us: int = 4 * S) -> Session:
    session = Session((0.0, 0.0), look_us=look_us)
    for reading, seconds in ((TABLET, 3.0), (TABLET, 3.0), (SOMEONE, 10.0)):
        if speech:
            session.speech(2.0)
        session.page(reading, seconds=seconds)
    return session


def test_a_look_at_someone_held_through_a_page_weighs_one_look() -> None:
    # Two pages read, then one spent looking at someone until it timed out, and no speech
    # to say where the face is: ten seconds of one steady look weigh as much as one page
    # read (11.2), which pulls the yaw much less than counting them frame by frame.
    weighed = _someone_after_two_readings(False).offset()[0]
    counted = _someone_after_two_readings(False, look_us=100 * S).offset()[0]
    assert counted > 15.0
    assert weighed < counted - 5.0


def test_with_speech_a_look_at_someone_makes_no_estimate() -> None:
    # The speeches' face anchors and the pages' tablet anchors then disagree (the look
    # outnumbers the readings): no estimate, the offset stays what the readings gave.
    session = _someone_after_two_readings(True)
    updates = session.calibrator.updates
    assert session.offset() == pytest.approx((0.0, 0.0), abs=1.0)
    assert session.calibrator.updates == updates


def test_the_first_page_is_corrected_from_the_greeting_and_its_first_reading() -> None:
    session = Session((3.0, 10.0))
    session.speech(2.5)  # the greeting, at the robot's face
    session.calibrator.shown(session.t_us)
    session.frames(2.9, TABLET)  # up to just before tablet_from + 2.5 s
    assert session.calibrator.offset_deg == (0.0, 0.0)  # page 1 starts as the paper's
    session.frames(0.2, TABLET)
    assert session.calibrator.updates == 1
    assert session.calibrator.estimate_deg == pytest.approx((3.0, 10.0), abs=1.5)
    yaw, pitch = session.calibrator.offset_deg
    assert 0.0 <= yaw < 1.5  # less D and more: the early dead zone
    assert 4.5 < pitch < 8.0
    session.frames(5.0, TABLET)
    assert session.calibrator.updates == 1  # once per page


@pytest.mark.parametrize("noise", [3.0, 8.0])
def test_a_zero_bias_reader_keeps_the_first_page_uncorrected(noise: float) -> None:
    for seed in range(5):
        session = Session((0.0, 0.0), seed=seed)
        session.frames(2.5, FACE, noise)
        session.calibrator.say(0, session.t_us)
        session.calibrator.shown(session.t_us)
        session.frames(6.0, TABLET, noise)
        assert session.calibrator.offset_deg == (0.0, 0.0)


@pytest.mark.parametrize("bias", [(0.0, 0.0), (0.0, -12.0), (4.0, 10.0)])
@pytest.mark.parametrize("listening", ["tablet", "elsewhere"])
def test_without_a_decisive_greeting_the_first_reading_alone_corrects_page_1(
    bias: tuple[float, float], listening: str
) -> None:
    # Read on, or looked away, through the greeting: it is left out, and the first reading,
    # one cluster at the tablet, gives the early estimate by itself (11.4).
    session = Session(bias)
    session.speech(2.5, TABLET if listening == "tablet" else (FACE[0] + 30.0, FACE[1]))
    session.calibrator.shown(session.t_us)
    session.frames(6.0, TABLET)
    assert session.calibrator.updates == 1
    # Within 2.5 degrees: here the face is only 15 degrees above the tablet, and the
    # mixture's face explanation pulls a lone reading cluster's pitch down by about 2.
    assert session.calibrator.estimate_deg == pytest.approx(bias, abs=2.5)
    dead = 2.0 + 8.0 / math.sqrt(25)  # D + sigma / sqrt(V): the 25 frames of [0.5, 3) s
    expected = tuple(math.copysign(max(0.0, abs(b) - dead), b) for b in bias)
    assert session.calibrator.offset_deg == pytest.approx(expected, abs=2.5)
    if bias == (0.0, 0.0):
        assert session.calibrator.offset_deg == (0.0, 0.0)


def test_a_first_reading_spent_glancing_about_gives_no_early_estimate() -> None:
    # Half a second on the tablet, half a second 30 degrees aside, without a decisive
    # greeting: two clusters, neither holding 70 % of the frames, so page 1 stays the paper's.
    session = Session((0.0, -12.0))
    session.speech(2.5, TABLET)
    session.calibrator.shown(session.t_us)
    for _ in range(6):
        session.frames(0.5, TABLET)
        session.frames(0.5, (TABLET[0] + 30.0, TABLET[1]))
    assert session.calibrator.updates == 0
    assert session.calibrator.offset_deg == (0.0, 0.0)


def test_the_correction_is_held_within_its_limit() -> None:
    session = Session((0.0, -20.0), max_offset_deg=10.0)
    for _ in range(3):
        session.speech(2.5)
        session.page()
    assert session.offset()[1] == -10.0


def test_a_large_offset_is_learnt_whole_only_when_speech_agrees() -> None:
    # 35 degrees down: speech and reading agree on it, so it is corrected past 25; from pages
    # alone, which a long look elsewhere could also give, the estimate stays within 25 (11.3).
    with_speech, alone = Session((0.0, -35.0)), Session((0.0, -35.0))
    for _ in range(3):
        with_speech.speech(2.5)
        with_speech.page()
        alone.page()
    assert with_speech.offset()[1] == pytest.approx(-35.0, abs=1.5)
    assert alone.offset()[1] == pytest.approx(-25.0)


def test_the_correction_leaves_out_what_the_margins_absorb() -> None:
    session = Session((1.5, -9.0), min_offset_deg=2.0)
    for _ in range(3):
        session.speech(2.5)
        session.page()
    _, pitch = session.offset()
    corrected = session.calibrator.offset_deg
    assert corrected[0] == 0.0  # |yaw| < 2: not corrected
    assert corrected[1] == pytest.approx(pitch + 2.0)
    assert pitch == pytest.approx(-9.0, abs=1.5)


def test_speech_alone_before_the_first_page_corrects_nothing() -> None:
    session = Session((0.0, -12.0))
    session.speech(5.0)
    assert session.offset() == (0.0, 0.0)
    assert session.calibrator.updates == 0


def test_frames_anchor_by_their_capture_time_whatever_the_order_of_the_news() -> None:
    """A speech told before its frames or after them, and a frame captured before a page
    show but processed after it, give the same estimate (live and replay agree)."""

    def run(say_first: bool, late_frame_after_show: bool) -> tuple[float, float]:
        rng = random.Random(3)
        gaze = [(TABLET[0] + rng.gauss(0, 3), TABLET[1] - 9 + rng.gauss(0, 3)) for _ in range(40)]
        face = [(FACE[0] + rng.gauss(0, 3), FACE[1] - 9 + rng.gauss(0, 3)) for _ in range(25)]
        cal = OffsetCalibrator(AdaptiveParams(), TARGETS, EYE)
        cal.shown(0)
        for i, (yaw, pitch) in enumerate(gaze):
            cal.before(i * 100_000)
            cal.observe(i * 100_000, yaw, pitch, EYE)
        cal.finished(4 * S)
        if say_first:
            cal.say(4 * S, 6_500_000)
        for i, (yaw, pitch) in enumerate(face[:-1]):
            t = 4 * S + i * 100_000
            cal.before(t)
            cal.observe(t, yaw, pitch, EYE)
        if not say_first:
            cal.say(4 * S, 6_500_000)
        last = 4 * S + 24 * 100_000
        if not late_frame_after_show:
            cal.before(last)
            cal.observe(last, *face[-1], EYE)
        cal.shown(6_500_000)
        if late_frame_after_show:  # in inference when the page was shown
            cal.before(last)
            cal.observe(last, *face[-1], EYE)
        cal.before(6_600_000)
        assert cal.updates == 2  # page 1's first reading alone, then the second show
        return cal.estimate_deg

    results = {run(a, b) for a in (True, False) for b in (True, False)}
    assert len(results) == 1
    (offset,) = results
    assert offset[1] == pytest.approx(-9.0, abs=1.5)


def test_explicit_anchors_start_the_first_page_corrected() -> None:
    config = load_config(overrides=['detector.kind="adaptive"'])
    offsets = calibrator(config)
    assert offsets is not None
    mapper = gaze_mapper(config, offsets)
    for _ in range(30):
        mapper.anchor(AnchorKind.FACE, FACE[0] + 5.0, FACE[1] - 10.0, None)
        mapper.anchor(AnchorKind.TABLET, TABLET[0] + 5.0, TABLET[1] - 10.0, None)
    offsets.shown(0)
    sample = mapper(0, FACE[0] + 5.0, FACE[1] - 10.0)
    assert offsets.estimate_deg == pytest.approx((5.0, -10.0), abs=0.5)
    assert offsets.offset_deg == pytest.approx((3.0, -8.0), abs=0.5)  # less the dead zone
    assert sample.aoi.value == "face"
    assert calibrator(load_config()) is None  # the paper's detector has none


def test_parameters_are_checked() -> None:
    for bad in (
        {"sigma_deg": 0.0},
        {"tablet_span_us": 0},
        {"pool": 0},
        {"bias_sd_deg": -1.0},
        {"look_us": 0},
    ):
        with pytest.raises(ValueError, match="adaptive"):
            AdaptiveParams(**bad)

"""The calibration check's summary (gazed.core.calibration): hit rates, offsets, correction."""

from __future__ import annotations

import math

import pytest

from gazed.config import Config, load_config
from gazed.config.builders import anchor_targets, calibrator, gaze_mapper
from gazed.core.adaptive import MIN_TABLET, AnchorKind
from gazed.core.calibration import (
    MIN_GAIN,
    CalibrationSummary,
    CheckFrame,
    CheckGeometry,
    describe,
    gaze_frames,
    summarize,
)
from gazed.core.labels import GazeMapper
from gazed.study.participant import Participant, Profile, Scene

PERIOD_US = 100_000  # 10 Hz
FRAMES = 30


def _check(
    config: Config, profile: Profile, seed: int = 1
) -> tuple[list[CheckFrame], list[CheckFrame]]:
    """A participant who looks at the robot's eyes for 3 s, then at the tablet's middle."""
    scene = Scene.from_config(config)
    who = Participant(profile, scene, seed)
    taken = []
    for target, first in ((scene.face, 0), (scene.tablet, 50)):
        who.fixate(target.centre)
        frames = []
        for i in range(first, first + FRAMES):
            t_us = i * PERIOD_US
            frames.append(CheckFrame(t_us, *who.gaze(t_us)))
        taken.append(frames)
    return taken[0], taken[1]


def _summary(
    config: Config, face: list[CheckFrame], tablet: list[CheckFrame]
) -> CalibrationSummary:
    adaptive = load_config(overrides=[*_overrides(config), 'detector.kind="adaptive"'])
    estimator = calibrator(adaptive)
    assert estimator is not None
    geometry = CheckGeometry(
        anchor_targets(config),
        config.geometry.eye_position_m,
        config.gaze.yaw_sign,
        config.gaze.pitch_sign,
    )

    def paper() -> GazeMapper:
        return gaze_mapper(config)

    return summarize(face, tablet, geometry=geometry, paper=paper, calibrator=estimator)


def _overrides(config: Config) -> list[str]:
    return [f"gaze.yaw_sign={config.gaze.yaw_sign}", f"gaze.pitch_sign={config.gaze.pitch_sign}"]


@pytest.mark.parametrize("yaw_sign", [1, -1])
def test_a_known_bias_is_recovered_and_its_correction_brings_the_hit_rates_up(
    yaw_sign: int,
) -> None:
    config = load_config(overrides=[f"gaze.yaw_sign={yaw_sign}"])
    bias = (4.0, 12.0)  # yaw, pitch: looking at the eyes reads above the face
    face, tablet = _check(config, Profile(bias_yaw_deg=bias[0], bias_pitch_deg=bias[1]))
    summary = _summary(config, face, tablet)
    for result in (summary.face, summary.tablet):
        assert result.frames == result.gaze_frames == FRAMES
        assert result.offset_deg is not None
        # The median of 30 frames with 7.5 degrees of noise: within about two degrees.
        assert result.offset_deg == pytest.approx(bias, abs=3.0)
        assert result.hit_rate is not None
        assert result.corrected_hit_rate is not None
        assert result.corrected_hit_rate > result.hit_rate
    assert summary.face.hit_rate is not None
    assert summary.face.hit_rate < 0.4  # the paper's AOIs see most looks at the eyes elsewhere
    # What a session subtracts: the estimate, less the AOIs' margin that absorbs a bias.
    dead = load_config().adaptive.min_offset_deg
    shrunk = tuple(math.copysign(max(0.0, abs(b) - dead), b) for b in bias)
    assert summary.correction_deg == pytest.approx(shrunk, abs=3.0)
    assert summary.gain is not None
    assert summary.gain > 0.3
    assert summary.improves
    fields = summary.fields()
    assert fields["improves"] is True
    assert fields["face"]["offset_deg"] == list(summary.face.offset_deg or ())


def test_without_a_bias_the_correction_changes_little() -> None:
    config = load_config()
    face, tablet = _check(config, Profile(noise_deg=2.0))
    summary = _summary(config, face, tablet)
    assert summary.face.hit_rate == 1.0
    assert summary.tablet.hit_rate is not None
    assert summary.tablet.hit_rate > 0.9
    assert summary.correction_deg == pytest.approx((0.0, 0.0), abs=1.5)
    assert summary.gain is not None
    assert abs(summary.gain) < MIN_GAIN
    assert not summary.improves
    lines = describe(summary.fields())
    assert "does not bring the hit rates up" in lines[2]


def test_the_correction_is_what_a_session_seeded_with_the_frames_starts_from() -> None:
    # A session seeds its mapper with the raw angles (it applies the signs); the summary
    # gives the calibrator signed angles: the two must agree, whatever the signs.
    config = load_config(overrides=["gaze.yaw_sign=-1", "gaze.pitch_sign=-1"])
    face, tablet = _check(config, Profile(bias_yaw_deg=-6.0, bias_pitch_deg=9.0), seed=4)
    summary = _summary(config, face, tablet)
    adaptive = load_config(overrides=[*_overrides(config), 'detector.kind="adaptive"'])
    seeded = calibrator(adaptive)
    assert seeded is not None
    mapper = gaze_mapper(adaptive, seeded)
    for kind, frames in ((AnchorKind.FACE, face), (AnchorKind.TABLET, tablet)):
        for frame in gaze_frames(frames, gaze_mapper(config)):
            assert frame.yaw_raw is not None
            assert frame.pitch_raw is not None
            mapper.anchor(kind, frame.yaw_raw, frame.pitch_raw, frame.eye_m)
    seeded.shown(10**9)
    seeded.before(10**9)
    assert seeded.offset_deg == summary.correction_deg


def test_frames_without_gaze_have_nothing_to_measure() -> None:
    config = load_config()
    nothing = [CheckFrame(i * PERIOD_US, None, None) for i in range(5)]
    summary = _summary(config, nothing, [])
    assert (summary.face.frames, summary.face.gaze_frames) == (5, 0)
    assert summary.face.hit_rate is None
    assert summary.face.offset_deg is None
    assert summary.tablet.frames == 0
    assert summary.gain is None
    assert not summary.improves
    assert summary.correction_deg == (0.0, 0.0)
    lines = describe(summary.fields())
    assert "no gaze, nothing to measure" in lines[0]
    assert "no gaze at either target" in lines[2]


def test_frames_the_spread_gate_drops_have_no_gaze() -> None:
    config = load_config(overrides=["gaze.max_spread_deg=10"])
    face, tablet = _check(config, Profile())
    unsure = [
        CheckFrame(f.t_us, f.yaw_raw, f.pitch_raw, spread_deg=20.0 if i % 2 else 5.0)
        for i, f in enumerate(face)
    ]
    summary = _summary(config, unsure, tablet)
    assert (summary.face.frames, summary.face.gaze_frames) == (FRAMES, FRAMES // 2)


def test_the_readable_summary_says_what_the_numbers_are() -> None:
    config = load_config()
    face, tablet = _check(config, Profile(bias_pitch_deg=-12.0), seed=2)
    summary = _summary(config, face, tablet)
    lines = describe(summary.fields())
    assert len(lines) == 4
    assert lines[0].startswith("face     30 frames,   30 with gaze: hit rate")
    assert "(paper's AOIs), corrected" in lines[0]
    assert "median offset yaw" in lines[1]
    assert "it brings the hit rates up" in lines[2]
    assert 'detector.kind = "adaptive" helps' in lines[2]
    assert "measured on the frames the correction was learnt from" in lines[3]


def test_too_few_tablet_frames_with_gaze_are_no_estimate_and_say_so() -> None:
    config = load_config()
    face, tablet = _check(config, Profile(bias_pitch_deg=12.0), seed=3)
    # The face lost at the tablet but for MIN_TABLET - 1 frames: no estimate is made.
    few = [
        f if i < MIN_TABLET - 1 else CheckFrame(f.t_us, None, None) for i, f in enumerate(tablet)
    ]
    summary = _summary(config, face, few)
    assert summary.tablet.gaze_frames == MIN_TABLET - 1
    assert not summary.estimated
    assert summary.correction_deg == (0.0, 0.0)
    assert summary.gain == 0.0
    assert not summary.improves
    fields = summary.fields()
    assert fields["estimated"] is False
    lines = describe(fields)
    assert len(lines) == 3
    assert f"none, fewer than {MIN_TABLET} frames with gaze at the tablet" in lines[2]
    assert "does not bring" not in lines[2]
    assert _summary(config, face, tablet).estimated

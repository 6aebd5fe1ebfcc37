"""One test per rule of algorithm.md sections 1 and 3-9, on the pure core."""

from __future__ import annotations

import math

import pytest

from gazed.config.builders import gaze_mapper
from gazed.core.aoi import Aoi, AoiMap, Rect
from gazed.core.clock import FrameClock
from gazed.core.detector import DetectorParams, State, StateDetector, Transition
from gazed.core.geometry import (
    IDENTITY,
    PlanePose,
    PlaneProjector,
    gaze_angles,
    gaze_direction,
    rotation_problem,
)
from gazed.core.metrics import PageOutcome, page_outcomes, success, timing_accuracy
from gazed.core.pages import (
    Event,
    Mode,
    PageAdvanced,
    PageSequence,
    PageShown,
    Reason,
    StateChanged,
)
from gazed.core.smoothing import GazeSmoother
from gazed.core.timebase import to_s, to_us
from gazed.core.watchdog import PageWatchdog
from tests.support.traces import config

S = 1_000_000  # one second in microseconds

# --- 1. time ---------------------------------------------------------------


def test_times_are_integer_microseconds() -> None:
    assert to_us(1.4) - to_us(0.4) == S  # in floats 1.4 - 0.4 < 1.0
    assert to_us(2.3) - S == to_us(1.3)
    assert to_us(0.0000004) == 0
    assert to_us(0.0000006) == 1
    assert to_s(1_500_000) == 1.5


# --- 1. directions and signs -------------------------------------------------


def test_straight_into_the_camera_is_minus_z() -> None:
    assert gaze_direction(0.0, 0.0) == pytest.approx((0.0, 0.0, -1.0))


def test_positive_pitch_looks_up_and_positive_yaw_to_the_cameras_left() -> None:
    up = gaze_direction(0.0, math.radians(30))
    left = gaze_direction(math.radians(30), 0.0)
    assert up[1] < 0  # towards -y, up in the image
    assert left[0] < 0  # towards -x, the camera's left
    assert up[2] < 0
    assert left[2] < 0


def test_gaze_angles_inverts_the_direction() -> None:
    for yaw, pitch in [(0.3, -0.2), (-1.0, 0.5), (2.5, 0.1), (0.0, -1.2)]:
        assert gaze_angles(gaze_direction(yaw, pitch)) == pytest.approx((yaw, pitch))


def test_signs_are_applied_once_to_raw_angles() -> None:
    plain = gaze_mapper(config("smoothing.window=1"))
    flipped = gaze_mapper(config("smoothing.window=1", "gaze.yaw_sign=-1", "gaze.pitch_sign=-1"))
    a = plain(0, 10.0, -12.0)
    b = flipped(0, -10.0, 12.0)
    assert (a.x_m, a.y_m, a.aoi) == (b.x_m, b.y_m, b.aoi)
    assert b.yaw_deg == pytest.approx(10.0)
    assert b.pitch_deg == pytest.approx(-12.0)


# --- 3. smoothing ----------------------------------------------------------


def test_smoothing_averages_the_last_n_and_fewer_while_filling() -> None:
    smooth = GazeSmoother(3, S)
    assert smooth(0, 3.0, 30.0) == (3.0, 30.0)
    assert smooth(1, 6.0, 0.0) == (4.5, 15.0)
    assert smooth(2, 9.0, 0.0) == (6.0, 10.0)
    assert smooth(3, 12.0, 0.0) == (9.0, 0.0)


def test_window_one_is_the_identity() -> None:
    smooth = GazeSmoother(1, S)
    assert [smooth(t, v, -v) for t, v in enumerate([1.0, 5.0, -2.0])] == [
        (1.0, -1.0),
        (5.0, -5.0),
        (-2.0, 2.0),
    ]


def test_smoothing_gap_clears_only_when_strictly_exceeded() -> None:
    smooth = GazeSmoother(2, 500_000)
    smooth(0, 10.0, 0.0)
    assert smooth(500_000, 20.0, 0.0) == (15.0, 0.0)  # exactly max_gap: kept
    assert smooth(1_000_001, 40.0, 0.0) == (40.0, 0.0)  # 1 us more: cleared first


def test_frames_without_gaze_do_not_enter_smoothing() -> None:
    mapper = gaze_mapper(config("smoothing.window=2", "smoothing.max_gap_s=0.5"))
    mapper(0, 10.0, 0.0)
    assert mapper(100_000, None, None).aoi is Aoi.NONE
    assert mapper(400_000, 20.0, 0.0).yaw_deg == pytest.approx(15.0)


def test_smoothing_is_not_reset_when_a_page_is_shown() -> None:
    # The mapper has no notion of pages: the sequence resets only the detector.
    mapper = gaze_mapper(config("smoothing.window=3"))
    mapper(0, 30.0, 0.0)
    sequence = PageSequence(2, StateDetector(config().detector.params()), 10 * S)
    sequence.show(50_000)
    assert mapper(100_000, 0.0, 0.0).yaw_deg == pytest.approx(15.0)


# --- 4. projection ---------------------------------------------------------


def test_straight_look_from_the_default_eye_hits_the_plane_below_it() -> None:
    project = PlaneProjector(PlanePose())
    assert project((0.0, -0.15, 1.0), gaze_direction(0.0, 0.0)) == pytest.approx((0.0, -0.15))


def test_looking_down_lands_lower_on_the_plane() -> None:
    project = PlaneProjector(PlanePose())
    point = project((0.0, 0.0, 1.0), gaze_direction(0.0, -math.atan(0.3)))
    assert point == pytest.approx((0.0, 0.3))


def test_no_intersection_when_parallel_or_looking_away() -> None:
    project = PlaneProjector(PlanePose())
    assert project((0.0, 0.0, 1.0), gaze_direction(0.0, math.pi / 2)) is None  # parallel
    assert project((0.0, 0.0, 1.0), gaze_direction(math.pi, 0.0)) is None  # s < 0
    assert project((0.0, 0.0, 1.0), (0.0, 0.0, 1e-10)) is None  # |denom| < 1e-9


def test_a_general_plane_pose() -> None:
    # The plane tilted back by 30 degrees about x and moved 0.2 m down.
    a = math.radians(30)
    rotation = ((1.0, 0.0, 0.0), (0.0, math.cos(a), -math.sin(a)), (0.0, math.sin(a), math.cos(a)))
    pose = PlanePose(rotation, (0.0, 0.2, 0.0))
    eye = (0.05, -0.1, 0.9)
    target = pose.to_camera(0.1, 0.05)
    direction = tuple(target[i] - eye[i] for i in range(3))
    assert PlaneProjector(pose)(eye, direction) == pytest.approx((0.1, 0.05))  # type: ignore[arg-type]


def test_rotations_need_orthonormal_columns_and_determinant_plus_one() -> None:
    assert rotation_problem(IDENTITY) is None
    reflection = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0))
    assert "determinant" in str(rotation_problem(reflection))
    assert "orthonormal" in str(rotation_problem(((1.0, 0.0, 0.0), (0.0, 2.0, 0.0), IDENTITY[2])))
    assert rotation_problem(((1.0, 1e-7, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))) is None
    with pytest.raises(ValueError, match="determinant"):
        PlanePose(reflection)


# --- 5. AOI ----------------------------------------------------------------


def test_aoi_bounds_are_inclusive_and_tablet_is_tested_first() -> None:
    tablet = Rect(0.0, 0.0, 1.0, 1.0)
    face = Rect(0.5, 0.5, 2.0, 2.0)
    aois = AoiMap(tablet, face)
    assert aois((0.0, 0.0)) is Aoi.TABLET
    assert aois((1.0, 1.0)) is Aoi.TABLET
    assert aois((0.75, 0.75)) is Aoi.TABLET  # in both: tablet wins
    assert aois((2.0, 2.0)) is Aoi.FACE
    assert aois((2.0000001, 2.0)) is Aoi.ELSEWHERE
    assert aois(None) is Aoi.ELSEWHERE


def test_a_frame_without_gaze_is_labelled_none() -> None:
    assert gaze_mapper(config())(0, None, None).aoi is Aoi.NONE


def test_rectangles_need_min_below_max() -> None:
    with pytest.raises(ValueError, match="x_min < x_max"):
        Rect(0.0, 0.0, 0.0, 1.0)


# --- 6. detector -------------------------------------------------------------


def detector(**kw: object) -> StateDetector:
    params: dict[str, object] = {"w_e_us": S, "w_d_us": S, "tau_e": 0.4, "tau_d": 0.5}
    params.update(kw)
    d = StateDetector(DetectorParams(**params))  # type: ignore[arg-type]
    d.reset(0)
    return d


def feed(d: StateDetector, *samples: tuple[float, Aoi]) -> list[Transition]:
    return [c for t, a in samples if (c := d(to_us(t), a)) is not None]


T, F, E, N = Aoi.TABLET, Aoi.FACE, Aoi.ELSEWHERE, Aoi.NONE


def test_no_decision_before_a_full_window_from_the_show_time() -> None:
    d = detector()
    assert feed(d, (0.0, T), (0.5, T), (0.999999, T)) == []
    assert feed(d, (1.0, T)) == [Transition(S, State.IDLE, State.ENGAGED)]


def test_full_window_is_measured_from_t0_for_disengagement_too() -> None:
    d = detector(w_d_us=2 * S)
    feed(d, (0.5, T), (1.0, T))
    assert d.state is State.ENGAGED
    assert feed(d, (1.5, F), (1.9, F), (1.95, F)) == []  # shown < W_d
    assert feed(d, (2.0, F)) == [Transition(2 * S, State.ENGAGED, State.DISENGAGED)]


def test_thresholds_are_strict() -> None:
    d = detector(tau_e=0.5, w_e_us=S)
    assert feed(d, (0.5, T), (1.0, E)) == []  # 1/2 == 0.5: not above
    assert feed(d, (1.2, T)) == [Transition(1_200_000, State.IDLE, State.ENGAGED)]  # 2/3


def test_tau_zero_needs_one_hit_and_tau_one_can_never_be_exceeded() -> None:
    d = detector(tau_e=0.0)
    assert feed(d, (1.0, E), (1.1, E)) == []
    assert feed(d, (1.2, T)) != []
    d = detector(tau_e=1.0)
    assert feed(d, *[(t / 10, T) for t in range(40)]) == []


def test_min_samples() -> None:
    d = detector(min_samples=3)
    assert feed(d, (0.5, T), (1.0, T)) == []  # 2 samples in (0, 1]
    assert feed(d, (1.1, T)) == [Transition(1_100_000, State.IDLE, State.ENGAGED)]


def test_a_sample_exactly_one_window_old_has_left_it() -> None:
    d = detector(tau_e=0.5)
    assert feed(d, (0.3, T), (0.9, T), (1.3, E)) == []  # (0.3, 1.3] = T, E: 1/2
    d = detector(tau_e=0.5)
    assert feed(d, (0.3, T), (0.9, T), (1.299999, E)) != []  # 0.3 still inside: 2/3


def test_window_keeps_samples_from_before_the_state_was_entered() -> None:
    d = detector(tau_e=0.0, tau_d=0.5)
    feed(d, (0.5, F), (0.9, F), (1.0, T))  # engaged at 1.0 on a tablet share of 1/3
    assert d.state is State.ENGAGED
    # At 1.1 the W_d window (0.1, 1.1] = F, F, T, F: 3/4 > 0.5 using pre-engagement faces.
    assert feed(d, (1.1, F)) == [Transition(1_100_000, State.ENGAGED, State.DISENGAGED)]


def test_at_most_one_transition_per_sample_and_disengaged_is_final() -> None:
    d = detector(tau_e=0.0, tau_d=0.0)
    # The T at 1.0 engages; the same sample does not also disengage although face > 0.
    assert feed(d, (0.5, F), (0.9, F), (1.0, F), (1.0, T)) == [
        Transition(S, State.IDLE, State.ENGAGED)
    ]
    assert feed(d, (1.1, F)) == [Transition(1_100_000, State.ENGAGED, State.DISENGAGED)]
    assert feed(d, (2.0, T), (3.0, T), (4.0, F)) == []
    assert d.state is State.DISENGAGED


def test_duplicate_timestamps_are_appended_one_at_a_time() -> None:
    d = detector(tau_e=0.4)
    # The first 1.0 row sees (0, 1.0] = T, E: 1/2 > 0.4. Had all three 1.0 rows been
    # appended before deciding, the share would be 1/4.
    changes = feed(d, (0.6, T), (1.0, E), (1.0, E), (1.0, E))
    assert changes == [Transition(S, State.IDLE, State.ENGAGED)]


def test_frames_without_gaze_are_not_samples_unless_counted() -> None:
    d = detector(tau_e=0.5)
    assert feed(d, (0.2, T), (0.5, N), (0.8, N), (1.0, T)) != []  # 2/2
    d = detector(tau_e=0.5, count_missing=True)
    assert feed(d, (0.2, T), (0.5, N), (0.8, N), (1.0, T)) == []  # 2/4
    assert feed(d, (1.1, T)) != []  # (0.1, 1.1]: T N N T T = 3/5


def test_a_none_frame_can_decide_when_counted() -> None:
    d = detector(tau_e=0.4, count_missing=True)
    assert feed(d, (0.1, T), (0.5, T), (1.0, N)) == [Transition(S, State.IDLE, State.ENGAGED)]


def test_reset_starts_a_page_idle_with_empty_windows() -> None:
    d = detector(tau_e=0.0)
    feed(d, (0.5, T), (1.0, T))
    d.reset(2 * S)
    assert d.state is State.IDLE
    assert feed(d, (2.5, T), (2.9, T)) == []  # the old tablet samples are gone and < W
    assert feed(d, (3.0, E)) != []


def test_detector_needs_a_page() -> None:
    d = StateDetector(DetectorParams(S, S, 0.4, 0.5))
    with pytest.raises(RuntimeError):
        d(0, T)


# --- 7. watchdog -----------------------------------------------------------


def test_watchdog_ties_go_to_the_watchdog() -> None:
    w = PageWatchdog(2 * S, 10 * S)
    assert w.deadline_us == 12 * S
    assert not w.accepts(2 * S - 1)
    assert w.accepts(2 * S)
    assert w.accepts(12 * S - 1)
    assert not w.accepts(12 * S)
    assert not w.expired(12 * S - 1)
    assert w.expired(12 * S)


def test_button_pages_have_no_deadline() -> None:
    w = PageWatchdog(0, None)
    assert w.deadline_us is None
    assert w.accepts(10**12)
    assert not w.expired(10**12)


def test_watchdog_grace_for_frames_captured_before_the_deadline() -> None:
    w = PageWatchdog(0, 10 * S)
    assert not w.grace_over(10 * S + 499_999, 500_000)
    assert w.grace_over(10 * S + 500_000, 500_000)


def test_frame_clock_keeps_the_minimum_offset_over_its_horizon() -> None:
    clock = FrameClock(2 * S)
    assert clock.offset_us is None
    clock.observe(100 * S + 50_000, 10 * S)  # 90.05 s offset (a delayed frame)
    clock.observe(100 * S + 130_000, 10 * S + 100_000)  # 90.03 s
    clock.observe(100 * S + 300_000, 10 * S + 200_000)  # 90.10 s
    assert clock.offset_us == 90 * S + 30_000
    assert clock.to_frame_time(101 * S) == 11 * S - 30_000
    clock.observe(103 * S, 13 * S - 50_000)  # the minimum has aged out
    assert clock.offset_us == 90 * S + 50_000
    with pytest.raises(RuntimeError):
        FrameClock(S).to_frame_time(0)


# --- 7, 8. page sequence ---------------------------------------------------


def sequence(pages: int = 3, mode: Mode = Mode.GAZE, timeout: int = 10 * S) -> PageSequence:
    return PageSequence(pages, StateDetector(DetectorParams(S, S, 0.4, 0.5)), timeout, mode)


def test_a_page_advances_by_gaze_at_the_deciding_sample() -> None:
    seq = sequence()
    assert seq.show(0) == PageShown(0, 1)
    for t in (0.5, 1.0):
        seq.sample(to_us(t), T)
    assert seq.state is State.ENGAGED
    seq.sample(to_us(1.5), F)
    events = seq.sample(to_us(2.0), F)
    assert events == [
        StateChanged(2 * S, 1, State.ENGAGED, State.DISENGAGED),
        PageAdvanced(2 * S, 1, Reason.GAZE),
    ]
    assert not seq.active
    assert seq.sample(to_us(2.1), F) == []  # between pages nothing counts


def test_a_page_advances_exactly_once() -> None:
    seq = sequence()
    seq.show(0)
    seq.timeout()
    with pytest.raises(RuntimeError):
        seq.timeout()
    assert seq.sample(to_us(5.0), T) == []


def test_timeout_is_exactly_t0_plus_timeout() -> None:
    seq = sequence(timeout=3 * S)
    seq.show(1_234_567)
    assert seq.timeout() == PageAdvanced(4_234_567, 1, Reason.TIMEOUT)


def test_per_page_timeouts() -> None:
    seq = PageSequence(2, StateDetector(DetectorParams(S, S, 0.4, 0.5)), [S, 5 * S])
    seq.show(0)
    assert seq.timeout().t_us == S
    seq.show(2 * S)
    assert seq.timeout().t_us == 7 * S


def test_the_scenario_ends_when_the_last_page_advances() -> None:
    seq = sequence(pages=2)
    seq.show(0)
    seq.timeout()
    seq.show(11 * S)
    assert not seq.finished
    seq.timeout()
    assert seq.finished
    with pytest.raises(RuntimeError):
        seq.show(30 * S)


def test_button_mode_has_no_timeout_and_a_shadow_detector() -> None:
    seq = sequence(mode=Mode.BUTTON)
    seq.show(0)
    assert seq.watchdog is not None
    assert seq.watchdog.deadline_us is None
    for t in (0.5, 1.0, 1.5, 2.0):
        events = seq.sample(to_us(t), T if t <= 1.0 else F)
    assert events == [StateChanged(2 * S, 1, State.ENGAGED, State.DISENGAGED)]  # no advance
    assert seq.active
    assert seq.press(to_us(30.0)) == PageAdvanced(30 * S, 1, Reason.BUTTON)
    with pytest.raises(RuntimeError):
        sequence().press(0)


# --- 9. metrics ------------------------------------------------------------


def _outcomes() -> list[PageOutcome]:
    events: list[Event] = [
        PageShown(0, 1),
        StateChanged(S, 1, State.IDLE, State.ENGAGED),
        StateChanged(5 * S, 1, State.ENGAGED, State.DISENGAGED),
        PageAdvanced(5 * S, 1, Reason.GAZE),
        PageShown(5 * S, 2),
        PageAdvanced(15 * S, 2, Reason.TIMEOUT),
        PageShown(15 * S, 3),
        StateChanged(16 * S, 3, State.IDLE, State.ENGAGED),
        StateChanged(20 * S, 3, State.ENGAGED, State.DISENGAGED),
        PageAdvanced(20 * S, 3, Reason.GAZE),
    ]
    return page_outcomes(events)


def test_success_counts_turns_and_reports_the_last_page_apart() -> None:
    result = success(_outcomes(), pages=3)
    assert (result.turns, result.successful) == (2, 1)
    assert result.rate == 0.5
    assert result.last_page is not None
    assert result.last_page.reason is Reason.GAZE


def test_an_unfinished_page_is_not_a_turn() -> None:
    outcomes = page_outcomes([PageShown(0, 1), PageAdvanced(S, 1, Reason.GAZE), PageShown(S, 2)])
    result = success(outcomes, pages=7)
    assert result.turns == 1
    assert result.last_page is None
    assert success([], pages=7).rate is None


def test_timing_accuracy_uses_an_inclusive_window() -> None:
    truth = {1: 4 * S, 2: 10 * S, 3: 22 * S}
    acc = timing_accuracy(_outcomes(), truth, pages=4, early_us=S, late_us=2 * S)
    # Page 1: completion 5 s vs truth 4 s (+1: on time); page 2: none; page 3: -2 s (early).
    assert (acc.evaluated, acc.on_time) == (3, 1)
    assert acc.accuracy == pytest.approx(1 / 3)
    assert acc.mean_latency_s == pytest.approx(-0.5)
    edge = timing_accuracy(_outcomes(), {1: 6 * S}, pages=4, early_us=S, late_us=0)
    assert edge.on_time == 1  # exactly early_s before the truth
    late = timing_accuracy(_outcomes(), {1: 3 * S}, pages=4, early_us=0, late_us=2 * S)
    assert late.on_time == 1  # exactly late_s after the truth


def test_timing_accuracy_scores_turns_only() -> None:
    truth = {1: 5 * S, 3: 20 * S}
    # With 3 pages, page 3 is the last page: its ending is not a turn.
    acc = timing_accuracy(_outcomes(), truth, pages=3, early_us=S, late_us=S)
    assert (acc.evaluated, acc.on_time) == (1, 1)
    unfinished = page_outcomes([PageShown(0, 1)])
    assert timing_accuracy(unfinished, {1: S}, pages=3, early_us=S, late_us=S).evaluated == 0


def test_clock_steps_are_confirmed_before_they_are_taken_out() -> None:
    from gazed.core.clock import ClockSteps, FrameClock

    clock, steps = FrameClock(10_000_000), ClockSteps(confirm=3)
    host = 1_000_000_000
    for i in range(10):  # frames every 100 ms, received 20 ms after capture
        t = steps.correct(clock, host + i * 100_000 + 20_000, i * 100_000)
        assert t == i * 100_000
        clock.observe(host + i * 100_000 + 20_000, t)
    # One frame 3 s late (a WiFi stall): held back, no step.
    assert steps.correct(clock, host + 1_000_000 + 3_000_000, 1_000_000) is None
    assert steps.correct(clock, host + 1_120_000, 1_100_000) == 1_100_000
    assert steps.correction_us == 0
    # The robot's clock steps back by 60 s: held until 3 frames agree, then corrected.
    held = [
        steps.correct(clock, host + 1_220_000 + k * 100_000, 1_200_000 + k * 100_000 - 60_000_000)
        for k in range(3)
    ]
    assert held[:2] == [None, None]
    assert held[2] == 1_400_000
    assert steps.correction_us == 60_000_000


def test_capture_times_hold_back_count_and_report_a_step_once() -> None:
    from gazed.core.clock import CaptureTimes, ClockSteps, FrameClock, Stamp

    times = CaptureTimes(FrameClock(10_000_000), ClockSteps(confirm=3))
    host = 1_000_000_000
    for i in range(10):  # frames every 100 ms, received 20 ms after capture
        assert times.stamp(host + i * 100_000 + 20_000, i * 100_000) == Stamp(i * 100_000, 0)
    assert times.clock.offset_us == host + 20_000
    # The robot's clock steps back by 60 s: two frames held back, the third confirms it.
    stamps = [
        times.stamp(host + 1_020_000 + k * 100_000, 1_000_000 + k * 100_000 - 60_000_000)
        for k in range(4)
    ]
    held, confirmed = [Stamp(None, 0)] * 2, Stamp(1_200_000, 60_000_000)
    assert stamps == [*held, confirmed, Stamp(1_300_000, 0)]
    assert (times.held_back, times.correction_us) == (2, 60_000_000)
    assert times.clock.offset_us == host + 20_000  # continuous: the offset did not move


def test_a_step_is_measured_by_the_least_delayed_frames_over_the_clocks_horizon() -> None:
    from gazed.core.clock import CaptureTimes, ClockSteps, FrameClock

    times = CaptureTimes(FrameClock(2 * S), ClockSteps(confirm=3))
    host = 1000 * S
    for i in range(30):  # 3 s of frames every 100 ms, received 20 ms after capture
        times.stamp(host + i * 100_000 + 20_000, i * 100_000)

    def after_step(k: int, delay_us: int) -> int | None:
        """The k-th frame after the robot's clock stepped back by 60 s."""
        capture_us = (30 + k) * 100_000
        return times.stamp(host + capture_us + delay_us, capture_us - 60 * S).t_us

    # Held back, the least delayed of them 50 ms: the step is first taken 30 ms too large.
    held = [after_step(k, d) for k, d in enumerate((90_000, 50_000, 70_000))]
    assert held == [None, None, 3_200_000 + 30_000]
    assert times.correction_us == 60 * S + 30_000
    assert after_step(3, 20_000) == 3_300_000  # a frame as fast as before: 30 ms less
    assert times.correction_us == 60 * S
    assert after_step(4, 40_000) == 3_400_000  # a slower one changes nothing
    # Once the clock's horizon (2 s) has passed since the step, its estimate holds.
    assert after_step(25, 0) == 5_500_000
    assert times.correction_us == 60 * S


def test_capture_times_of_a_source_without_its_own_clock_are_its_own() -> None:
    from gazed.core.clock import CaptureTimes, FrameClock, Stamp

    times = CaptureTimes(FrameClock(10_000_000))
    assert times.stamp(5_000_000, 0) == Stamp(0, 0)
    assert times.stamp(5_100_000, -60_000_000) == Stamp(-60_000_000, 0)  # never a step
    assert (times.held_back, times.correction_us) == (0, 0)


@pytest.mark.parametrize("hold_s", [3, 30])  # steps closer than the clock's horizon, and not
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_clock_steps_add_up_no_error_over_100_jittered_steps(seed: int, hold_s: int) -> None:
    # Each step measured by the median of its frames was too large by the median delay,
    # and the errors added up: 2.1 to 2.7 s after 100 steps here (algorithm.md, 13).
    import random

    from gazed.core.clock import CaptureTimes, ClockSteps, FrameClock

    rng = random.Random(seed)
    times = CaptureTimes(FrameClock(10 * S), ClockSteps())
    period_us, frames = S // 10, hold_s * 10  # 10 Hz
    source_us, handed_on = 0, []  # the robot's clock toggles between +0 and +5 s
    for k in range(101):  # the first hold, then 100 steps
        if k:
            source_us = 5 * S - source_us
        for i in range(frames):
            true_us = (k * frames + i) * period_us
            host_us = 1000 * S + true_us + rng.randint(0, 50_000)  # 0-50 ms delay
            t_us = times.stamp(host_us, true_us + source_us).t_us
            if t_us is not None:
                handed_on.append(t_us)
    assert times.held_back == 100 * 4  # ClockSteps confirms each step on its 5th frame
    assert abs(times.correction_us + source_us) < period_us  # the error that adds up
    assert handed_on == sorted(handed_on)  # a refined step never puts a frame back in time

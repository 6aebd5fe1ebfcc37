"""Hypothesis properties of the geometry and of replay."""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from gazed.config import load_config
from gazed.core.geometry import PlanePose, PlaneProjector, gaze_angles, gaze_direction
from gazed.record.trace import parse_trace
from gazed.study.replay import replay_trace

finite = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def rotations(draw: st.DrawFn) -> tuple[tuple[float, float, float], ...]:
    """A proper rotation from a random unit quaternion."""
    q = [draw(st.floats(-1, 1, allow_nan=False)) for _ in range(4)]
    norm = math.sqrt(sum(v * v for v in q))
    if norm < 1e-3:
        q, norm = [1.0, 0.0, 0.0, 0.0], 1.0
    w, x, y, z = (v / norm for v in q)
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


@settings(max_examples=300)
@given(
    rotation=rotations(),
    origin=st.tuples(finite, finite, finite),
    point=st.tuples(finite, finite),
    eye_in_plane=st.tuples(finite, finite),
    distance=st.floats(0.2, 3.0),
)
def test_a_look_at_a_plane_point_projects_back_onto_it(
    rotation: Any, origin: Any, point: Any, eye_in_plane: Any, distance: float
) -> None:
    pose = PlanePose(rotation, origin)
    normal = tuple(rotation[i][2] for i in range(3))
    base = pose.to_camera(*eye_in_plane)
    eye = tuple(base[i] + distance * normal[i] for i in range(3))
    target = pose.to_camera(*point)
    yaw, pitch = gaze_angles(tuple(target[i] - eye[i] for i in range(3)))
    hit = PlaneProjector(pose)(eye, gaze_direction(yaw, pitch))
    assert hit is not None
    # Angles and back lose a few ulps of the direction; at a grazing look over a metre that
    # is some nanometres on the plane (hypothesis found 4e-9).
    assert math.isclose(hit[0], point[0], abs_tol=1e-7)
    assert math.isclose(hit[1], point[1], abs_tol=1e-7)


@settings(max_examples=200)
@given(rotation=rotations(), eye=st.tuples(finite, finite, st.floats(0.2, 2.0)))
def test_looking_away_from_the_plane_never_hits_it(rotation: Any, eye: Any) -> None:
    pose = PlanePose(rotation)
    normal = tuple(rotation[i][2] for i in range(3))
    side = sum(normal[i] * eye[i] for i in range(3))
    if abs(side) < 1e-3:
        return
    away = tuple(math.copysign(1.0, side) * n for n in normal)
    assert PlaneProjector(pose)(eye, away) is None


LABELS = ["tablet", "face", "elsewhere", "none"]


@st.composite
def aoi_traces(draw: st.DrawFn) -> list[str]:
    n = draw(st.integers(1, 150))
    t, lines = 0, ["t,aoi"]
    for _ in range(n):
        t += draw(st.sampled_from([0, 50_000, 100_000, 100_000, 150_000, 700_000]))
        lines.append(f"{t / 1e6},{draw(st.sampled_from(LABELS))}")
    return lines


@st.composite
def settings_(draw: st.DrawFn) -> tuple[list[str], int, float]:
    w_e = draw(st.sampled_from([0.3, 0.5, 1.0, 1.5]))
    w_d = draw(st.sampled_from([0.3, 0.5, 1.0, 1.5]))
    overrides = [
        f"detector.w_e={w_e}",
        f"detector.w_d={w_d}",
        f"detector.tau_e={draw(st.sampled_from([0.0, 0.2, 0.4, 0.6]))}",
        f"detector.tau_d={draw(st.sampled_from([0.0, 0.3, 0.5]))}",
        f"detector.min_samples={draw(st.integers(1, 3))}",
        f"detector.count_missing={draw(st.sampled_from(['true', 'false']))}",
        f"scenario.timeout_s={draw(st.sampled_from([1.0, 2.5, 10.0]))}",
    ]
    return overrides, draw(st.integers(1, 7)), draw(st.sampled_from([0.0, 0.1, 0.45]))


def _run(lines: list[str], s: tuple[list[str], int, float]) -> tuple[Any, Any]:
    overrides, pages, transition = s
    config = load_config(overrides=overrides)
    result = replay_trace(
        parse_trace(lines, "p"), config, pages=pages, transitions_us=round(transition * 1e6)
    )
    return config, result


@settings(max_examples=200, deadline=None)
@given(lines=aoi_traces(), s=settings_())
def test_no_transition_before_a_full_window(lines: list[str], s: Any) -> None:
    config, result = _run(lines, s)
    shown = {}
    for e in result.timeline:
        if e["event"] == "page":
            shown[e["page"]] = e["t"]
        elif e["event"] == "state":
            w = config.detector.w_e if e["to"] == "engaged" else config.detector.w_d
            assert round((e["t"] - shown[e["page"]]) * 1e6) >= round(w * 1e6)


@settings(max_examples=200, deadline=None)
@given(lines=aoi_traces(), s=settings_())
def test_a_page_never_advances_twice(lines: list[str], s: Any) -> None:
    _, result = _run(lines, s)
    advances = Counter(e["page"] for e in result.timeline if e["event"] == "advance")
    shows = Counter(e["page"] for e in result.timeline if e["event"] == "page")
    assert all(n == 1 for n in advances.values())
    assert all(n == 1 for n in shows.values())
    assert set(advances) <= set(shows)
    assert len(shows) <= result.pages
    # A gaze completion and a timeout never both end a page.
    for outcome in result.outcomes:
        if outcome.reason is not None and outcome.reason.value == "timeout":
            assert outcome.completion_us is None


@settings(max_examples=200, deadline=None)
@given(lines=aoi_traces(), s=settings_())
def test_timeouts_happen_exactly_timeout_s_after_the_page(lines: list[str], s: Any) -> None:
    config, result = _run(lines, s)
    timeout_us = round(config.scenario.timeout_s * 1e6)
    for outcome in result.outcomes:
        if outcome.reason is not None and outcome.reason.value == "timeout":
            assert outcome.advanced_us == outcome.shown_us + timeout_us
        if outcome.advanced_us is not None:
            assert outcome.advanced_us - outcome.shown_us <= timeout_us


@settings(max_examples=100, deadline=None)
@given(lines=aoi_traces(), s=settings_())
def test_replaying_twice_gives_identical_output(lines: list[str], s: Any) -> None:
    assert _run(lines, s)[1].timeline == _run(lines, s)[1].timeline


@settings(max_examples=200, deadline=None)
@given(lines=aoi_traces(), s=settings_())
def test_the_timeline_is_in_time_order_then_sample_state_advance_page(
    lines: list[str], s: Any
) -> None:
    _, result = _run(lines, s)
    rank = {"sample": 0, "state": 1, "advance": 2, "page": 3}
    keys = [(round(e["t"] * 1e6), rank[e["event"]]) for e in result.timeline]
    assert keys == sorted(keys)
    assert sum(e["event"] == "sample" for e in result.timeline) == len(lines) - 1

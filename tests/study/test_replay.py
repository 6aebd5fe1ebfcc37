"""Replay's own rules (algorithm.md, 8, 10): the page schedule, the transition gap, the end."""

from __future__ import annotations

import pytest

from gazed.config import load_config
from gazed.errors import ConfigError
from gazed.record.trace import parse_trace
from gazed.study.replay import replay_trace
from tests.support.traces import aoi_trace, replay_lines

TIMEOUT_1S = ("scenario.timeout_s=1.0",)


def test_page_one_is_shown_at_the_first_rows_time() -> None:
    events = replay_lines(aoi_trace((3.25, "tablet")))
    assert events == [{"event": "page", "t": 3.25, "page": 1}]


def test_watchdog_advances_are_emitted_up_to_the_last_row_inclusive() -> None:
    events = replay_lines(aoi_trace((0.0, "none"), (1.0, "none")), *TIMEOUT_1S, pages=3)
    assert events == [
        {"event": "page", "t": 0.0, "page": 1},
        {"event": "advance", "t": 1.0, "page": 1, "reason": "timeout"},
        {"event": "page", "t": 1.0, "page": 2},
    ]
    events = replay_lines(aoi_trace((0.0, "none"), (0.999999, "none")), *TIMEOUT_1S, pages=3)
    assert [e["event"] for e in events] == ["page"]


def test_several_timeouts_between_two_rows() -> None:
    events = replay_lines(aoi_trace((0.0, "none"), (3.5, "none")), *TIMEOUT_1S, pages=7)
    assert [(e["event"], e["t"], e["page"]) for e in events] == [
        ("page", 0.0, 1),
        ("advance", 1.0, 1),
        ("page", 1.0, 2),
        ("advance", 2.0, 2),
        ("page", 2.0, 3),
        ("advance", 3.0, 3),
        ("page", 3.0, 4),
    ]


def test_transition_gap_and_a_page_whose_show_time_is_after_the_last_row() -> None:
    lines = aoi_trace((0.0, "none"), (1.2, "none"), (1.5, "tablet"), (2.7, "none"))
    events = replay_lines(lines, *TIMEOUT_1S, pages=3, transition_s=0.5)
    assert [(e["event"], e["t"], e["page"]) for e in events] == [
        ("page", 0.0, 1),
        ("advance", 1.0, 1),
        ("page", 1.5, 2),
        ("advance", 2.5, 2),
    ]  # page 3 would be shown at 3.0 > 2.7


def test_rows_during_a_transition_count_for_no_page() -> None:
    config = load_config(overrides=TIMEOUT_1S)
    lines = aoi_trace((0.0, "tablet"), (1.2, "tablet"), (1.5, "tablet"))
    result = replay_trace(parse_trace(lines, "x"), config, pages=2, transitions_us=500_000)
    samples = [e for e in result.timeline if e["event"] == "sample"]
    assert [s["page"] for s in samples] == [1, None, 2]


def test_the_transition_defaults_to_the_config_and_the_option_overrides_it() -> None:
    lines = aoi_trace((0.0, "none"), (1.2, "none"), (1.3, "none"))
    shown = replay_lines(lines, *TIMEOUT_1S, "scenario.transition_s=0.3", pages=2)
    assert shown[-1] == {"event": "page", "t": 1.3, "page": 2}
    shown = replay_lines(lines, *TIMEOUT_1S, "scenario.transition_s=0.3", pages=2, transition_s=0.0)
    assert shown[-1] == {"event": "page", "t": 1.0, "page": 2}


def test_rows_after_the_last_page_count_for_no_page() -> None:
    config = load_config(overrides=TIMEOUT_1S)
    lines = aoi_trace((0.0, "tablet"), (1.0, "tablet"), (2.0, "tablet"))
    result = replay_trace(parse_trace(lines, "x"), config, pages=1)
    assert [e["page"] for e in result.timeline if e["event"] == "sample"] == [1, None, None]
    assert result.outcomes[0].reason is not None


def test_per_page_transitions_of_a_recording() -> None:
    config = load_config(overrides=TIMEOUT_1S)
    lines = aoi_trace((0.0, "none"), (10.0, "none"))
    result = replay_trace(parse_trace(lines, "x"), config, pages=3, transitions_us=[200_000, 0])
    shows = [e["t"] for e in result.timeline if e["event"] == "page"]
    assert shows == [0.0, 1.2, 2.2]
    with pytest.raises(ValueError, match="need 2 transitions"):
        replay_trace(parse_trace(lines, "x"), config, pages=3, transitions_us=[1])


def test_the_deciding_sample_belongs_to_its_page_even_with_no_transition() -> None:
    lines = aoi_trace(
        *[(t / 10, "tablet") for t in range(11)], *[(1.1 + t / 10, "face") for t in range(10)]
    )
    config = load_config()
    result = replay_trace(parse_trace(lines, "x"), config, pages=2)
    advance = next(e for e in result.timeline if e["event"] == "advance")
    deciding = [e for e in result.timeline if e["event"] == "sample" and e["t"] == advance["t"]]
    assert deciding[0]["page"] == 1


def test_face_eye_mode_needs_eye_columns() -> None:
    config = load_config(overrides=["geometry.eye=face"])
    with pytest.raises(ConfigError, match="eye_x,eye_y,eye_z"):
        replay_trace(parse_trace(["t,yaw,pitch", "0,1,2"], "x"), config)
    lines = ["t,yaw,pitch,eye_x,eye_y,eye_z", "0,0,0,0.0,0.2,1.0", "0.1,,,,,"]
    result = replay_trace(parse_trace(lines, "x"), config)
    first = result.timeline[0]
    assert (first["x"], first["y"], first["aoi"]) == (0.0, 0.2, "tablet")


def test_angle_samples_carry_their_plane_point() -> None:
    config = load_config(overrides=["smoothing.window=1", "geometry.eye_position_m=[0,0,1]"])
    result = replay_trace(parse_trace(["t,yaw,pitch", "0,0,-16.69924423", "0.1,,"], "x"), config)
    samples = [e for e in result.timeline if e["event"] == "sample"]
    assert samples[0]["x"] == 0.0
    assert samples[0]["y"] == pytest.approx(0.3)
    assert samples[0]["aoi"] == "tablet"
    assert samples[1] == {
        "event": "sample", "t": 0.1, "page": None, "aoi": "none", "x": None, "y": None,
    }  # fmt: skip

"""In a button session the button turns the pages and the detector runs in shadow: every
count of its would-be completions, in replay and report, says "shadow detector", and a
gaze session's keep saying "by gaze"."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.cli import run_cli
from tests.support.recordings import simulated_by_cli


def _simulated(study: Path, condition: str) -> Path:
    return simulated_by_cli(study, "p01", condition, 3, 3)


def test_replay_of_a_button_session_names_the_shadow_detector(tmp_path: Path) -> None:
    result = run_cli("replay", _simulated(tmp_path, "button"))
    assert result.code == 0, result.err
    assert "by gaze" not in result.out
    assert "turns: 2, completed by the shadow detector: " in result.out
    assert "shadow detector idle -> engaged" in result.out
    assert "the shadow detector's would-be completion per page" in result.out
    assert "timing-aware accuracy of the shadow detector [-1 s, +2 s]" in result.out


def test_replay_of_a_gaze_session_says_by_gaze(tmp_path: Path) -> None:
    result = run_cli("replay", _simulated(tmp_path, "gaze"))
    assert result.code == 0, result.err
    assert "turns: 2, by gaze: " in result.out
    assert "shadow" not in result.out


def test_report_names_the_shadow_detector_for_button_sessions(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib", reason="gazed report needs matplotlib (gazed[report])")
    for condition in ("gaze", "button"):
        _simulated(tmp_path / "study", condition)
    result = run_cli("report", tmp_path / "study", "--out", tmp_path / "out")
    assert result.code == 0, result.err
    assert "button: 1 participant, the shadow detector's success rate mean" in result.out
    assert "gaze: 1 participant, success rate mean" in result.out
    html = (tmp_path / "out" / "index.html").read_text()
    # One row per condition and one per session, the button's named as the shadow's.
    assert html.count("<td>button (shadow detector)</td>") == 2
    assert html.count("<td>gaze</td>") == 2
    assert html.count("<th>completed by gaze (button: by the shadow detector)</th>") == 2
    assert "the shadow detector's would-be completions" in html
    assert "<th>by gaze</th>" not in html

"""``gazed report`` on simulated sessions (every file) and on two tiny hand-made sessions
whose numbers are counted by hand."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

pytest.importorskip("matplotlib", reason="gazed report needs matplotlib (gazed[report])")

from gazed.config import load_config, to_toml
from gazed.recorder import FORMAT_VERSION, Recorder
from gazed.recording import read_recording
from gazed.report import build_report
from tests.conftest import run_cli
from tests.test_tuning import _recordings

S = 1_000_000  # microseconds


def _hand_made(
    root: Path, name: str, condition: str, pages: list[tuple[float, float, str]]
) -> Path:
    """Three-page sessions: (shown, advanced, reason) per page, seconds; one frame per
    page on the tablet and one at the face, the latter deciding gaze advances."""
    config = load_config()
    recorder = Recorder.create(
        root,
        name,
        config_toml=to_toml(config),
        meta={"session": name, "participant": "p1", "condition": condition},
    )
    recorder.record(
        "start",
        format=FORMAT_VERSION,
        session=name,
        participant="p1",
        condition=condition,
        timeouts_us=[10 * S] * 3,
    )
    previous = None
    for number, (shown, advanced, reason) in enumerate(pages, start=1):
        recorder.record(
            "page",
            event="shown",
            page=number,
            t_us=round(shown * S),
            transition_us=None if previous is None else round((shown - previous) * S),
            deadline_us=None,
        )
        recorder.record(
            "frame",
            t_us=round((shown + 0.5) * S),
            aoi="tablet",
            page=number,
            x=0.0,
            y=0.3,
            yaw=0.0,
            pitch=-24.0,
            yaw_raw=0.0,
            pitch_raw=-24.0,
        )
        recorder.record(
            "frame",
            t_us=round((advanced - 0.1) * S),
            aoi="face",
            page=number,
            x=0.0,
            y=0.0,
            yaw=0.0,
            pitch=-8.0,
            yaw_raw=0.0,
            pitch_raw=-8.0,
        )
        if reason != "timeout":
            recorder.record(
                "state",
                page=number,
                t_us=round((shown + 0.5) * S),
                **{"from": "idle", "to": "engaged"},
            )
        if reason == "gaze":
            recorder.record(
                "state",
                page=number,
                t_us=round(advanced * S),
                **{"from": "engaged", "to": "disengaged"},
            )
        recorder.record("advance", page=number, t_us=round(advanced * S), reason=reason)
        previous = advanced
    recorder.record("end", reason="finished")
    recorder.finish()
    return recorder.folder


def test_the_numbers_match_a_hand_count(tmp_path: Path) -> None:
    gaze = _hand_made(
        tmp_path / "r", "g", "gaze", [(0, 5, "gaze"), (6, 16, "timeout"), (17, 20, "gaze")]
    )
    button = _hand_made(
        tmp_path / "r", "b", "button", [(0, 12, "button"), (13, 17, "button"), (18, 21, "button")]
    )
    recordings = [read_recording(gaze), read_recording(button)]
    report = build_report(recordings, tmp_path / "out")
    # Gaze: turns are pages 1 and 2 (page 3 is the last), one by gaze: 50 %.
    # Button: no disengaged state recorded, so the shadow detector completed none: 0 %.
    assert report.per_participant == {"gaze": {"p1": 0.5}, "button": {"p1": 0.0}}
    with (tmp_path / "out" / "pages.csv").open() as stream:
        rows = list(csv.DictReader(stream))
    durations = [(r["session"], r["page"], float(r["duration_s"])) for r in rows]
    assert durations == [
        ("g", "1", 5.0),
        ("g", "2", 10.0),
        ("g", "3", 3.0),
        ("b", "1", 12.0),
        ("b", "2", 4.0),
        ("b", "3", 3.0),
    ]
    # The paper's rule: button page 1 took 12 s > 10 s; it goes, with gaze page 1.
    strict = build_report(recordings, tmp_path / "strict", exclude_slow_button=True)
    assert [(p.session, p.page) for p in strict.pages if p.excluded] == [("g", 1), ("b", 1)]
    assert strict.per_participant["gaze"] == {"p1": 0.0}  # only page 2 is left: a timeout
    html = (tmp_path / "strict" / "index.html").read_text()
    assert "Excluded: button trials over 10 s and their paired gaze trials (2 pages)" in html
    with (tmp_path / "out" / "samples.csv").open() as stream:
        samples = list(csv.DictReader(stream))
    assert len(samples) == 12
    assert {s["aoi"] for s in samples} == {"tablet", "face"}


def test_every_file_on_simulated_sessions(tmp_path: Path) -> None:
    _recordings(tmp_path / "recs", count=4)
    result = run_cli("report", tmp_path / "recs", "--out", tmp_path / "out")
    assert result.code == 0, result.err
    names = {p.name for p in (tmp_path / "out").iterdir()}
    expected = {
        "index.html",
        "samples.csv",
        "pages.csv",
        "success_per_participant.png",
        "page_durations.png",
        "gaze_allocation.png",
        "gaze_heatmap.png",
    }
    assert expected <= names
    assert sum(n.startswith("timeline_") for n in names) == 4
    for name in names:
        if name.endswith(".png"):
            assert (tmp_path / "out" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    html = (tmp_path / "out" / "index.html").read_text()
    for name in expected - {"index.html"}:
        assert name in html
    assert run_cli("report", tmp_path / "nothing", "--out", tmp_path / "x").code == 2

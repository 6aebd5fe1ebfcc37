"""``gazed report`` on simulated sessions (every file) and on two tiny hand-made sessions
whose numbers are counted by hand."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("matplotlib", reason="gazed report needs matplotlib (gazed[report])")

from gazed.core.pages import Mode
from gazed.record.reader import read_recording
from gazed.study.report import build_report
from tests.support.cli import run_cli
from tests.support.live import hand_made
from tests.support.paths import modes, usual_umask
from tests.support.recordings import simulated_recordings

S = 1_000_000  # microseconds


def _hand_made(
    root: Path, name: str, condition: str, pages: list[tuple[float, float, str]]
) -> Path:
    """Three-page sessions: (shown, advanced, reason) per page, seconds; one frame per
    page on the tablet and one at the face, the latter deciding gaze advances."""
    records: list[tuple[str, dict[str, Any]]] = []
    previous = None
    for number, (shown, advanced, reason) in enumerate(pages, start=1):
        transition = None if previous is None else round((shown - previous) * S)
        records.append(
            (
                "page",
                {
                    "event": "shown",
                    "page": number,
                    "t_us": round(shown * S),
                    "transition_us": transition,
                    "deadline_us": None,
                },
            )
        )
        for t, aoi, y, pitch in (
            (shown + 0.5, "tablet", 0.3, -24.0),
            (advanced - 0.1, "face", 0.0, -8.0),
        ):
            records.append(
                (
                    "frame",
                    {
                        "t_us": round(t * S),
                        "aoi": aoi,
                        "page": number,
                        "x": 0.0,
                        "y": y,
                        "yaw": 0.0,
                        "pitch": pitch,
                        "yaw_raw": 0.0,
                        "pitch_raw": pitch,
                    },
                )
            )
        if reason != "timeout":
            records.append(
                (
                    "state",
                    {
                        "page": number,
                        "t_us": round((shown + 0.5) * S),
                        "from": "idle",
                        "to": "engaged",
                    },
                )
            )
        if reason == "gaze":
            records.append(
                (
                    "state",
                    {
                        "page": number,
                        "t_us": round(advanced * S),
                        "from": "engaged",
                        "to": "disengaged",
                    },
                )
            )
        records.append(("advance", {"page": number, "t_us": round(advanced * S), "reason": reason}))
        previous = advanced
    records.append(("end", {"reason": "finished"}))
    recording = hand_made(root, name, records, participant="p1", condition=condition, pages=3)
    return recording.folder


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
    assert strict.per_participant[Mode.GAZE] == {"p1": 0.0}  # only page 2 is left: a timeout
    html = (tmp_path / "strict" / "index.html").read_text()
    assert "Excluded: button trials over 10 s and their paired gaze trials (2 pages)" in html
    with (tmp_path / "out" / "samples.csv").open() as stream:
        samples = list(csv.DictReader(stream))
    assert len(samples) == 12
    assert {s["aoi"] for s in samples} == {"tablet", "face"}


def test_every_file_on_simulated_sessions(tmp_path: Path) -> None:
    simulated_recordings(tmp_path / "recs", count=4)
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


def test_report_files_are_0600_and_its_folders_0700_whatever_the_umask(tmp_path: Path) -> None:
    simulated_recordings(tmp_path / "recs", count=1)
    out = tmp_path / "made" / "out"
    again = tmp_path / "again"
    again.mkdir()
    (again / "samples.csv").write_text("an older report's table\n")
    (again / "samples.csv").chmod(0o644)
    with usual_umask():
        for folder in (out, again):
            result = run_cli("report", tmp_path / "recs", "--out", folder)
            assert result.code == 0, result.err
    made = modes(tmp_path / "made")
    assert {p.name for p in made} >= {"samples.csv", "pages.csv", "index.html", "gaze_heatmap.png"}
    for path, mode in made.items():
        assert mode == (0o700 if path.is_dir() else 0o600), (path, oct(mode))
    # A folder given that is there already is the user's; an older report's file in it is
    # made private as it is written over.
    for path, mode in modes(again).items():
        if path != again:
            assert mode == 0o600, (path, oct(mode))


def test_the_terminal_and_the_page_count_the_same_participants(tmp_path: Path) -> None:
    study = tmp_path / "study"
    for seed in range(1, 5):
        made = run_cli(
            "simulate", "--recording", study, "--participant", f"p0{seed}", "--seed", str(seed)
        )
        assert made.code == 0, made.err
    # A one-page session has no turn: its participant has no success rate to count.
    made = run_cli("simulate", "--recording", study, "--participant", "p05", "--pages", "1")
    assert made.code == 0, made.err
    result = run_cli("report", study, "--out", tmp_path / "out")
    assert result.code == 0, result.err
    lines = result.out.splitlines()
    assert lines[0] == "5 sessions, 5 participants"
    counted = "4 of 5 participants (1 with no turn to count)"
    assert lines[1].startswith(f"gaze: {counted}, success rate mean ")
    page = (tmp_path / "out" / "index.html").read_text()
    assert "<p>5 sessions, 5 participants.</p>" in page
    assert f"<tr><td>gaze</td><td>{counted}</td>" in page

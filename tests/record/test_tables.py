"""Recordings as pandas tables: the columns, their units and dtypes, on simulated and
hand-made recordings; an empty one; hostile ones refused in one line; docs/recording.md's
analysis run as written; pandas missing."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from contextlib import redirect_stdout
from io import StringIO
from pathlib import Path
from typing import Any

import pytest

from gazed.errors import MissingFileError, RecordingError
from gazed.record.reader import read_recording
from gazed.record.schema import Kind
from tests.support.live import hand_made
from tests.support.paths import REPO
from tests.support.recordings import simulated_by_cli

pd = pytest.importorskip("pandas", reason="the recording tables need pandas (gazed[analysis])")

from gazed.record import load_tables  # noqa: E402  (after the skip: the tables need pandas)

WHO = ["session", "participant", "condition"]
FRAMES = [
    *WHO,
    "t_s",
    "seq",
    "received_s",
    "yaw_raw_deg",
    "pitch_raw_deg",
    "yaw_spread_deg",
    "pitch_spread_deg",
    "face_x_min_px",
    "face_y_min_px",
    "face_x_max_px",
    "face_y_max_px",
    "face_score",
    "eye_x_m",
    "eye_y_m",
    "eye_z_m",
    "yaw_deg",
    "pitch_deg",
    "x_m",
    "y_m",
    "aoi",
    "page",
    "late",
    "face_ms",
    "preprocess_ms",
    "model_ms",
    "postprocess_ms",
    "core_ms",
    "latency_ms",
]
PAGES = [
    *WHO,
    "page",
    "t_s",
    "transition_s",
    "deadline_t_s",
    "url",
    "advanced_t_s",
    "reason",
    "duration_s",
    "truth_t_s",
]
STATES = [*WHO, "page", "t_s", "from_state", "to_state"]
MARKS = [*WHO, "page", "t_s", "after_advance", "label"]
ADVANCES = [*WHO, "page", "t_s", "reason", "acted_t_s"]
SESSIONS = [*WHO, "started_utc", "pages", "pages_shown", "frames", "end_reason", "torn"]


def _kind(dtype: Any) -> str:
    """A column's dtype in the doc's words."""
    if isinstance(dtype, pd.StringDtype):
        return "string"
    if isinstance(dtype, pd.Int64Dtype):
        return "Int64"
    return str(dtype)


def _kinds(frame: Any) -> dict[str, str]:
    return {column: _kind(dtype) for column, dtype in frame.dtypes.items()}


def _dtype(column: str) -> str:
    """The dtype docs/recording.md gives a column, by its name."""
    if column in {"seq", "page", "pages", "pages_shown", "frames"}:
        return "Int64"
    if column in {"late", "after_advance", "torn"}:
        return "bool"
    if column.endswith(("_s", "_ms", "_deg", "_m", "_px")) or column == "face_score":
        return "float64"
    return "string"


def test_a_simulated_study_is_one_table_per_kind_with_units(tmp_path: Path) -> None:
    gaze = simulated_by_cli(tmp_path, "p01", "gaze", 3, 4)
    button = simulated_by_cli(tmp_path, "p02", "button", 4, 4)
    tables = load_tables(tmp_path)
    for frame, columns in [
        (tables.sessions, SESSIONS),
        (tables.frames, FRAMES),
        (tables.pages, PAGES),
        (tables.states, STATES),
        (tables.marks, MARKS),
        (tables.advances, ADVANCES),
    ]:
        assert list(frame.columns) == columns
        assert _kinds(frame) == {c: _dtype(c) for c in columns}
    assert list(tables.sessions["participant"]) == ["p01", "p02"]
    assert list(tables.sessions["condition"]) == ["gaze", "button"]

    recording = read_recording(gaze)
    frames = tables.frames[tables.frames["session"] == recording.session]
    records = recording.of(Kind.FRAME)
    assert list(frames["t_s"]) == [r["t_us"] / 1e6 for r in records]
    assert list(frames["yaw_deg"]) == [r["yaw"] for r in records]
    assert list(frames["aoi"]) == [r["aoi"] for r in records]
    # A simulated recording knows nothing of the live run's host clock or the vision path.
    assert frames[["received_s", "latency_ms", "model_ms", "face_score"]].isna().all().all()
    assert frames["seq"].isna().all()

    pages = tables.pages[tables.pages["session"] == recording.session]
    shown = recording.of(Kind.PAGE)
    advances = {r["page"]: r for r in recording.of(Kind.ADVANCE)}
    assert list(pages["page"]) == [1, 2, 3, 4]
    expected = [(advances[r["page"]]["t_us"] - r["t_us"]) / 1e6 for r in shown]
    assert list(pages["duration_s"]) == pytest.approx(expected)
    truth = (gaze / "annotations.csv").read_text().splitlines()[1:]
    assert list(pages["truth_t_s"]) == pytest.approx([float(line.split(",")[1]) for line in truth])
    assert set(tables.advances["reason"]) <= {"gaze", "timeout", "button"}
    assert set(tables.advances[tables.advances["condition"] == "button"]["reason"]) == {"button"}
    assert not read_recording(button).of(Kind.MARK)
    assert tables.marks.empty


def _full_recording(root: Path) -> Path:
    """A button session as a live run writes it, with marks (one labelled) and presses."""
    shown = {"event": "shown", "page": 1, "t_us": 1_000_000, "url": "http://t/p1?key={key}"}
    frame = {
        "t_us": 1_500_000,
        "seq": 42,
        "received_us": 9_000_123,
        "yaw_raw": 3.5,
        "pitch_raw": -20.0,
        "yaw_spread": 1.25,
        "pitch_spread": 2.5,
        "face": [10.0, 20.0, 110.0, 140.0, 0.9],
        "eye": [0.1, -0.2, 0.8],
        "yaw": 3.0,
        "pitch": -19.0,
        "x": 0.05,
        "y": -0.25,
        "aoi": "tablet",
        "page": 1,
        "late": False,
        "timings_ms": {"face": 4.0, "preprocess": 1.5, "model": 12.0, "postprocess": 0.5},
        "latency_ms": 31.5,
    }
    records: list[tuple[str, dict[str, Any]]] = [
        ("page", {**shown, "transition_us": None, "deadline_us": None}),
        ("frame", frame),
        ("state", {"page": 1, "t_us": 1_500_000, "from": "idle", "to": "engaged"}),
        ("mark", {"page": 1, "t_us": 2_000_000, "label": "finished"}),
        ("button", {"page": 1, "t_us": 2_500_000, "on_page": 1}),
        ("advance", {"page": 1, "t_us": 2_500_000, "reason": "button", "acted_us": 2_510_000}),
        ("mark", {"page": 1, "t_us": 2_600_000, "after_advance": True}),
        ("page", {**shown, "page": 2, "t_us": 4_000_000, "transition_us": 1_500_000}),
        ("frame", {"t_us": 4_100_000, "yaw_raw": None, "pitch_raw": None, "eye": None}),
        ("end", {"reason": "stopped"}),
    ]
    return hand_made(root, "s-live", records, participant="p07", condition="button").folder


def test_a_live_runs_fields_arrive_in_their_units(tmp_path: Path) -> None:
    tables = load_tables(_full_recording(tmp_path))
    first, second = tables.frames.to_dict("records")
    assert first | {"session": "s-live"} == {
        "session": "s-live",
        "participant": "p07",
        "condition": "button",
        "t_s": 1.5,
        "seq": 42,
        "received_s": 9.000123,
        "yaw_raw_deg": 3.5,
        "pitch_raw_deg": -20.0,
        "yaw_spread_deg": 1.25,
        "pitch_spread_deg": 2.5,
        "face_x_min_px": 10.0,
        "face_y_min_px": 20.0,
        "face_x_max_px": 110.0,
        "face_y_max_px": 140.0,
        "face_score": 0.9,
        "eye_x_m": 0.1,
        "eye_y_m": -0.2,
        "eye_z_m": 0.8,
        "yaw_deg": 3.0,
        "pitch_deg": -19.0,
        "x_m": 0.05,
        "y_m": -0.25,
        "aoi": "tablet",
        "page": 1,
        "late": False,
        "face_ms": 4.0,
        "preprocess_ms": 1.5,
        "model_ms": 12.0,
        "postprocess_ms": 0.5,
        "core_ms": pytest.approx(float("nan"), nan_ok=True),
        "latency_ms": 31.5,
    }
    assert tables.frames[["page", "aoi", "seq", "yaw_deg"]].iloc[1].isna().all()
    assert second["t_s"] == 4.1

    marks = tables.marks
    assert list(marks["t_s"]) == [2.0, 2.6]
    assert list(marks["after_advance"]) == [False, True]
    assert marks["label"][0] == "finished"
    assert marks["label"][1] is pd.NA

    pages = tables.pages.to_dict("records")
    assert [p["url"] for p in pages] == ["http://t/p1?key={key}"] * 2
    assert (pages[0]["advanced_t_s"], pages[0]["reason"], pages[0]["duration_s"]) == (
        2.5,
        "button",
        1.5,
    )
    # The first mark is the page's ground truth; page 2 never advanced.
    assert pages[0]["truth_t_s"] == 2.0
    assert pages[1]["transition_s"] == 1.5
    assert pd.isna(pages[1]["reason"])
    assert pd.isna(pages[1]["duration_s"])
    assert pd.isna(pages[1]["truth_t_s"])
    assert tables.advances.to_dict("records")[0]["acted_t_s"] == 2.51
    assert list(tables.states["to_state"]) == ["engaged"]
    assert tables.sessions.to_dict("records")[0]["end_reason"] == "stopped"
    assert tables.sessions.to_dict("records")[0]["pages_shown"] == 2


def test_an_empty_recording_has_every_column_and_no_row(tmp_path: Path) -> None:
    tables = load_tables(hand_made(tmp_path, "empty", []).folder)
    for frame, columns in [
        (tables.frames, FRAMES),
        (tables.pages, PAGES),
        (tables.states, STATES),
        (tables.marks, MARKS),
        (tables.advances, ADVANCES),
    ]:
        assert frame.empty
        assert _kinds(frame) == {c: _dtype(c) for c in columns}
    (session,) = tables.sessions.to_dict("records")
    assert (session["pages_shown"], session["frames"], session["torn"]) == (0, 0, False)
    assert pd.isna(session["end_reason"])


def _with_line(folder: Path, into: Path, old: str, new: str) -> Path:
    """A copy of the recording ``folder`` with the first line holding ``old`` changed."""
    shutil.copytree(folder, into)
    stream = into / "session.jsonl"
    lines = stream.read_text().splitlines()
    number = next(i for i, line in enumerate(lines) if old in line)
    lines[number] = lines[number].replace(old, new)
    stream.write_text("\n".join(lines) + "\n")
    return into


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        # What the reader refuses, the tables refuse with the reader's line.
        ('"yaw": 3.0', '"yaw": 1e400', "jsonl:3: the frame record's yaw must be null or a finite"),
        ('"seq": 42', '"seq": 99999999999999999999', "session.jsonl:3: seq is an integer outside"),
        ('"t_us": 2500000, "reason": "button"', '"t_us": 2500000, "reason": "why"', "reason must"),
        # What only the tables read, they check themselves, naming the line and the field.
        ('"latency_ms": 31.5', '"latency_ms": "slow"', "3: the frame record's latency_ms must"),
        ('"face": [10.0,', '"face": [true,', "3: the frame record's face must be null or [x_min"),
        ('"model": 12.0', '"model": [12]', "3: the frame record's timings_ms.model must be"),
        ('"timings_ms": {', '"timings_ms": 5, "z9": {', "3: the frame record's timings_ms must"),
        ('"label": "finished"', '"label": 3', "5: the mark record's label must be null or a"),
        ('"after_advance": true', '"after_advance": 1', "8: the mark record's after_advance must"),
        ('"acted_us": 2510000', '"acted_us": 2.5', "7: the advance record's acted_us must be"),
        ('"url": "http', '"url": ["http"], "z9": "', "2: the page record's url must be null or"),
    ],
)
def test_a_hostile_recording_is_one_line(tmp_path: Path, old: str, new: str, expected: str) -> None:
    folder = _full_recording(tmp_path / "good")
    broken = _with_line(folder, tmp_path / "broken", old, new)
    with pytest.raises(RecordingError) as refused:
        load_tables(broken)
    line = str(refused.value)
    assert "\n" not in line
    assert line.startswith(str(broken / "session.jsonl"))
    assert expected in line
    if old.startswith(('"yaw"', '"seq"', '"t_us"')):
        with pytest.raises(RecordingError) as reader:
            read_recording(broken)
        assert str(reader.value) == line


def test_what_is_not_a_recording_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(MissingFileError, match="absent: not a recording, nor a folder of"):
        load_tables(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError, match="empty: not a recording, nor a folder of"):
        load_tables(tmp_path / "empty")


def _doc_snippet() -> str:
    """docs/recording.md's analysis: the indented block that loads the tables."""
    text = (REPO / "docs" / "recording.md").read_text()
    blocks = re.findall(r"\n\n((?:    .*\n)+)", text)
    (snippet,) = [b for b in blocks if "load_tables" in b]
    return textwrap.dedent(snippet)


def test_the_docs_three_line_analysis_runs_as_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    snippet = _doc_snippet()
    assert len(snippet.strip().splitlines()) == 3
    study = tmp_path / "recordings"
    folders = [
        simulated_by_cli(study, "p01", "gaze", 1, 3),
        simulated_by_cli(study, "p01", "button", 2, 3),
        simulated_by_cli(study, "p02", "gaze", 5, 3, "--reading-s", "9"),
        simulated_by_cli(study, "p03", "gaze", 6, 3, "--reading-s", "2"),
    ]
    monkeypatch.chdir(tmp_path)
    out = StringIO()
    with redirect_stdout(out):
        exec(snippet, {})  # the doc's own text, run as a reader would
    # The medians, from the records themselves.
    durations: dict[tuple[int, str], list[float]] = {}
    for folder in folders:
        recording = read_recording(folder)
        advanced = {r["page"]: r["t_us"] for r in recording.of(Kind.ADVANCE)}
        for shown in recording.of(Kind.PAGE):
            key = (shown["page"], recording.condition.value)
            durations.setdefault(key, []).append((advanced[shown["page"]] - shown["t_us"]) / 1e6)
    lines = out.getvalue().splitlines()
    assert lines[0].split() == ["condition", "button", "gaze"]
    rows = {int(line.split()[0]): line.split()[1:] for line in lines[2:]}
    assert sorted(rows) == [1, 2, 3]
    for page, (button, gaze) in rows.items():
        assert float(button) == pytest.approx(durations[(page, "button")][0], abs=1e-6)
        # Three sessions unlike each other: their median is none of their means.
        assert float(gaze) == pytest.approx(sorted(durations[(page, "gaze")])[1], abs=1e-6)


def test_without_pandas_the_tables_say_what_to_install(tmp_path: Path) -> None:
    folder = simulated_by_cli(tmp_path, "p01", "gaze", 1, 2)
    blocker = tmp_path / "blocker" / "pandas"
    blocker.mkdir(parents=True)
    (blocker / "__init__.py").write_text("raise ImportError('pandas is not installed')\n")
    script = (
        "import sys\n"
        "from gazed.errors import DependencyError\n"
        "from gazed.record import load_tables\n"
        "try:\n"
        "    load_tables(sys.argv[1])\n"
        "except DependencyError as why:\n"
        "    print(why)\n"
    )
    path = os.pathsep.join([str(blocker.parent), str(REPO)])
    done = subprocess.run(
        [sys.executable, "-c", script, str(folder)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": path},
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout == "gazed's recording tables need pandas: pip install 'gazed[analysis]'\n"
    assert json.dumps(done.stderr) == '""'

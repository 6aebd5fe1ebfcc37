"""Recordings are files anyone may have edited: the names that ``gazed analyze`` and ``gazed
report`` make from a recording's session name stay inside ``--out`` (and ``--annotations``),
and the text they copy into CSV files is never a spreadsheet's formula."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from gazed.errors import OutputError
from gazed.record.paths import MAX_NAME, inside, safe_name
from gazed.record.reader import read_recording
from tests.support.cli import run_cli
from tests.support.live import hand_made
from tests.support.models import write_brightness_model
from tests.support.recordings import simulated_recordings


def _rename(folder: Path, session: str) -> None:
    """Give a recording another session name, as an edited file would have it."""
    stream = folder / "session.jsonl"
    lines = stream.read_text().splitlines()
    start = json.loads(lines[0])
    start["session"] = session
    stream.write_text("\n".join([json.dumps(start), *lines[1:]]) + "\n")


def _everything_under(root: Path) -> set[Path]:
    return {p.resolve() for p in root.rglob("*")}


def _only_in(out: Path, written: set[Path]) -> bool:
    """Whether everything ``written`` is ``out``, in it, or a folder made on the way to it."""
    out = out.resolve()
    return bool(written) and all(p.is_relative_to(out) or out.is_relative_to(p) for p in written)


def test_safe_names_keep_clean_ones_and_never_collide() -> None:
    assert safe_name("p3-gaze-20240101T120000") == "p3-gaze-20240101T120000"
    hostile = ["../../escaped", "/../../escaped", "..", ".", "", "a/b", "a_b-", "-rf", "x" * 300]
    names = [safe_name(text) for text in hostile]
    assert len(set(names)) == len(names)
    for name in names:
        assert name
        assert name[0] not in ".-"
        assert "/" not in name
        assert len(name) <= MAX_NAME
        assert safe_name(name) == name  # a cleaned name is clean


def test_inside_refuses_a_link_out_of_the_folder(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "link").symlink_to(tmp_path)
    with pytest.raises(OutputError, match="resolves outside"):
        inside(tmp_path / "out", "link")
    assert inside(tmp_path / "out", "fine") == tmp_path / "out" / "fine"


def test_analyze_writes_inside_out_whatever_the_session_is_called(tmp_path: Path) -> None:
    cv2 = pytest.importorskip("cv2")
    import numpy as np

    (folder,) = simulated_recordings(tmp_path / "recs", count=1)
    _rename(folder, "../../escaped")
    video = tmp_path / "session.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (64, 48))
    for level in range(0, 250, 25):
        writer.write(np.full((48, 64, 3), level, dtype=np.uint8))
    writer.release()
    model = write_brightness_model(tmp_path / "brightness.onnx")
    out = tmp_path / "a" / "b" / "out"
    before = _everything_under(tmp_path)
    result = run_cli(
        "analyze",
        video,
        "--pages-from",
        folder,
        "--out",
        out,
        "--set",
        f"model.path={json.dumps(str(model))}",
        "--set",
        "face.detector=none",
    )
    assert result.code == 0, result.err
    written = _everything_under(tmp_path) - before
    assert _only_in(out, written), written
    (made,) = out.iterdir()
    assert made.name == f"{safe_name('../../escaped')}-analysed"
    assert read_recording(made).session == made.name


def test_report_names_its_files_inside_out_and_reads_only_annotations(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib", reason="gazed report needs matplotlib (gazed[report])")
    folders = simulated_recordings(tmp_path / "recs", count=3)
    hostile = ["../../escaped", "/../../escaped", "../secret"]
    for folder, session in zip(folders, hostile, strict=True):
        _rename(folder, session)
    out = tmp_path / "a" / "out"
    # With these already there, the names as recorded would reach outside both folders.
    (out / "timeline_").mkdir(parents=True)
    annotations = tmp_path / "a" / "annotations"
    annotations.mkdir()
    (tmp_path / "a" / "secret.csv").write_text("not the annotations of any session\n")
    before = _everything_under(tmp_path)
    result = run_cli("report", tmp_path / "recs", "--out", out, "--annotations", annotations)
    assert result.code == 0, result.err
    written = _everything_under(tmp_path) - before
    assert _only_in(out, written), written
    html = (out / "index.html").read_text()
    for session in hostile:
        name = f"timeline_{safe_name(session)}.png"
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
        assert f"src='{name}'" in html


def test_recorded_text_a_spreadsheet_would_run_is_written_as_text(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib", reason="gazed report needs matplotlib (gazed[report])")
    link = '=HYPERLINK("http://evil.example/?leak="&A1,"open")'
    shown = {"event": "shown", "page": 1, "t_us": 0, "transition_us": None, "deadline_us": None}
    frame = {"yaw_raw": -0.5, "pitch_raw": -20.0, "eye": None, "yaw": -0.5, "pitch": -20.0}
    hand_made(
        tmp_path / "recs",
        "+session",
        [
            ("page", shown),
            ("frame", {"t_us": 5, **frame, "x": -0.1, "y": -0.2, "aoi": "@SUM(A1)", "page": 1}),
            ("frame", {"t_us": 9, **frame, "x": -0.1, "y": -0.2, "aoi": "\tx", "page": 1}),
            ("advance", {"page": 1, "t_us": 100, "reason": "timeout"}),
            ("page", {**shown, "page": 2, "t_us": 200, "transition_us": 100}),
            ("frame", {"t_us": 250, **frame, "x": 0.1, "y": 0.2, "aoi": "-1+1", "page": 2}),
        ],
        participant=link,
    )
    out = tmp_path / "out"
    assert run_cli("report", tmp_path / "recs", "--out", out).code == 0
    with (out / "samples.csv").open(newline="") as stream:
        samples = list(csv.DictReader(stream))
    with (out / "pages.csv").open(newline="") as stream:
        pages = list(csv.DictReader(stream))
    for row in samples + pages:
        assert (row["session"], row["participant"]) == ("'+session", "'" + link)
    assert [s["aoi"] for s in samples] == ["'@SUM(A1)", "'\tx", "'-1+1"]
    # Numbers are never text: a negative one is written as a number.
    assert [(s["yaw_deg"], s["x_m"]) for s in samples] == [("-0.5", "-0.1")] * 2 + [("-0.5", "0.1")]
    assert [p["page"] for p in pages] == ["1", "2"]

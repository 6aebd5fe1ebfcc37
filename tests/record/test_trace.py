"""Trace parsing: every bad row is exit 2 with its line number and reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from gazed.core.aoi import Aoi
from gazed.errors import MissingFileError, TraceError
from gazed.record.annotations import read_annotations
from gazed.record.trace import AngleRow, format_angle_rows, parse_trace, read_trace
from tests.support.cli import run_cli


def test_angle_trace_with_extra_columns_in_any_order() -> None:
    trace = parse_trace(["frame,pitch,t,yaw", "0,-5,0.0,3", "1,,0.1,", "2,1e1,0.2,-2.5"], "x")
    assert trace.kind == "angles"
    assert trace.rows == [
        AngleRow(0, 3.0, -5.0),
        AngleRow(100_000, None, None),
        AngleRow(200_000, -2.5, 10.0),
    ]


def test_aoi_trace() -> None:
    trace = parse_trace(["t,aoi", "0,tablet", "0.1,none", "0.1,face", "0.3,elsewhere"], "x")
    assert trace.kind == "aoi"
    assert [r.aoi for r in trace.rows] == [Aoi.TABLET, Aoi.NONE, Aoi.FACE, Aoi.ELSEWHERE]  # type: ignore[union-attr]


def test_angles_win_over_an_aoi_column_and_blank_lines_are_skipped() -> None:
    trace = parse_trace(["t,yaw,pitch,aoi", "0,1,2,face", "", "0.1,,,none"], "x")
    assert trace.kind == "angles"
    assert len(trace.rows) == 2


@pytest.mark.parametrize(
    ("lines", "expected"),
    [
        (["t,yaw,pitch", "0,1,2", "abc,1,2"], "x:3: t = 'abc' is not a number"),
        (["t,yaw,pitch", "0,1,2", ",1,2"], "x:3: t is empty"),
        (["t,yaw,pitch", "0,nan,2"], "x:2: yaw = nan: nan and inf are not allowed"),
        (["t,yaw,pitch", "0,1,inf"], "x:2: pitch = inf: nan and inf are not allowed"),
        (["t,yaw,pitch", "nan,1,2"], "x:2: t = nan: nan and inf are not allowed"),
        (["t,yaw,pitch", "0,180.5,2"], "x:2: yaw = 180.5: must be within [-180, 180] degrees"),
        (["t,yaw,pitch", "0,1,-181"], "x:2: pitch = -181: must be within [-180, 180] degrees"),
        (["t,yaw,pitch", "0,1,2", "1,1,2", "0.5,1,2"], "x:4: t goes backwards: 0.5 after 1"),
        (["t,yaw,pitch", "0,1,"], "x:2: pitch is empty but the other angle is not"),
        (["t,yaw,pitch", "0,,2"], "x:2: yaw is empty but the other angle is not"),
        (["t,yaw,pitch", "0,1"], "x:2: no pitch column: the row has 2 fields, the header 3"),
        (["t,yaw,pitch", "0,1,2", "0.1"], "x:3: no yaw column: the row has 1 fields"),
        (["t,yaw,pitch", "1_0,1,2"], "x:2: t = '1_0' is not a number"),
        (["t,t,aoi", "0,0,face"], "x:1: column 't' appears more than once"),
        (["t,yaw,pitch", "0,x,2"], "x:2: yaw = 'x' is not a number"),
        (["t,aoi", "0,tablet", "0.1,tab"], "x:3: aoi = 'tab' is not an AOI; allowed: tablet,"),
        (["t,aoi", "0,Tablet"], "x:2: aoi = 'Tablet' is not an AOI"),
        (["t,aoi", "0,"], "x:2: aoi = '' is not an AOI"),
        (["time,yaw,pitch", "0,1,2"], "x:1: no 't' column"),
        (["t,yaw", "0,1"], "x:1: a 'yaw' and a 'pitch' column go together; no 'pitch'"),
        (["t,x", "0,1"], "x:1: no yaw,pitch or aoi columns"),
        (["t,yaw,pitch"], "x: no rows after the header"),
        ([], "x: empty file"),
    ],
)
def test_bad_rows(lines: list[str], expected: str) -> None:
    with pytest.raises(TraceError) as caught:
        parse_trace(lines, "x")
    assert str(caught.value).startswith(expected)


def test_line_numbers_count_physical_lines(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text('t,yaw,pitch,note\n0,1,2,"two\nlines"\n\n0.1,1,999,x\n')
    with pytest.raises(TraceError, match=r"t.csv:5: pitch = 999"):
        read_trace(path)


@pytest.mark.parametrize(
    "body",
    ["t,yaw,pitch\n0,1,2\n0.1,nan,3\n", "t,aoi\n0,face\n0.1,gaze\n", "t,yaw,pitch\n1,1,1\n0,1,1\n"],
)
def test_cli_exits_2_with_the_line_number(tmp_path: Path, body: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(body)
    result = run_cli("replay", path, "--json")
    assert result.code == 2
    assert result.out == ""
    assert f"{path}:3:" in result.err
    assert result.err.count("\n") == 1


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(MissingFileError, match="cannot read the trace"):
        read_trace(tmp_path / "absent.csv")
    binary = tmp_path / "b.csv"
    binary.write_bytes(b"\xff\xfe\x00t")
    with pytest.raises(TraceError, match="not a UTF-8 text file"):
        read_trace(binary)
    with pytest.raises(MissingFileError, match="cannot read the annotations"):
        read_annotations(tmp_path / "absent.csv")
    with pytest.raises(TraceError, match="cannot read the annotations"):
        read_annotations(binary)


def test_a_byte_order_mark_and_crlf_line_ends_are_read(tmp_path: Path) -> None:
    path = tmp_path / "excel.csv"
    path.write_bytes(b"\xef\xbb\xbft,aoi\r\n0,tablet\r\n0.1,face\r\n")
    assert [r.t_us for r in read_trace(path).rows] == [0, 100_000]


def test_eye_columns() -> None:
    trace = parse_trace(["t,yaw,pitch,eye_x,eye_y,eye_z", "0,1,2,0,-0.1,0.9", "0.1,,,,,"], "x")
    assert trace.has_eye
    assert trace.rows[0] == AngleRow(0, 1.0, 2.0, (0.0, -0.1, 0.9))
    with pytest.raises(TraceError, match="x:2: a frame with gaze needs eye_x"):
        parse_trace(["t,yaw,pitch,eye_x,eye_y,eye_z", "0,1,2,0,,0.9"], "x")
    with pytest.raises(TraceError, match="need all of eye_x,eye_y,eye_z"):
        parse_trace(["t,yaw,pitch,eye_x", "0,1,2,0"], "x")


def test_written_traces_read_back() -> None:
    rows = [AngleRow(0, 1.25, -3.5), AngleRow(100_001, None, None), AngleRow(200_000, -180, 180)]
    assert parse_trace(list(format_angle_rows(rows)), "x").rows == rows

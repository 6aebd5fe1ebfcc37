"""A recording's ``anchors`` record (the calibration check a session started from): read
back deeply checked, so that a damaged or hostile one is one error line naming its file
and line, and a good one is replayed into the adaptive detector."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

import pytest

from gazed.errors import RecordingError
from gazed.record.reader import read_recording
from gazed.study.replay import replay_recording
from tests.support.cli import run_cli
from tests.support.live import hand_made

ADAPTIVE = ('detector.kind="adaptive"',)
SHOWN = {"event": "shown", "page": 1, "t_us": 0, "transition_us": None, "deadline_us": None}
GOOD_ROWS = {"face": [[1.0, -7.0, None], [2, -6, [0.0, 0.1, 1.2]]], "tablet": [[0.5, -20.0, None]]}


def _records(anchors: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    frames = [
        ("frame", {"t_us": t, "yaw_raw": 1.0, "pitch_raw": -21.0}) for t in range(10, 400, 100)
    ]
    return [("anchors", anchors), ("page", SHOWN), *frames]


def _with_anchors_line(folder: Path, line: str, into: Path) -> Path:
    """A copy of ``folder`` whose anchors record (line 2) is ``line``."""
    shutil.rmtree(into, ignore_errors=True)
    shutil.copytree(folder, into)
    lines = (into / "session.jsonl").read_text().splitlines()
    assert json.loads(lines[1])["type"] == "anchors"
    lines[1] = line
    (into / "session.jsonl").write_text("\n".join(lines) + "\n")
    return into


def test_good_anchors_are_read_back_and_replayed(tmp_path: Path) -> None:
    anchors = {"source": "check-1", **GOOD_ROWS}
    recording = hand_made(tmp_path, "good", _records(anchors), overrides=ADAPTIVE)
    assert recording.anchors() == [
        ("face", 1.0, -7.0, None),
        ("face", 2.0, -6.0, (0.0, 0.1, 1.2)),
        ("tablet", 0.5, -20.0, None),
    ]
    assert len(replay_recording(recording, recording.config()).samples) == 4


def _bad(rows: Any, target: str = "face") -> str:
    return json.dumps({"type": "anchors", "source": "check-1", **GOOD_ROWS, target: rows})


BAD = [
    ('{"type": "anchors", "face": [], "tablet": []}', "has no string source"),
    (_bad(None), "has no list face: rows of [yaw, pitch, eye]"),
    (_bad({"0": [1, 2, None]}), "has no list face"),
    (_bad([[1, 2, None], "x"]), "face row 2 must be [yaw, pitch, eye]"),
    (_bad([[1, 2]]), "face row 1 must be"),
    (_bad([[1, 2, None, 4]]), "face row 1 must be"),
    (_bad([["1", 2, None]]), "face row 1 must be"),
    (_bad([[True, 2, None]]), "face row 1 must be"),
    (_bad([[1, None, None]]), "face row 1 must be"),
    (_bad([[180.5, 2, None]]), "face row 1 must be"),
    (_bad([[1, -181, None]], "tablet"), "tablet row 1 must be"),
    (_bad([[1, 2, [0, 0]]]), "face row 1 must be"),
    (_bad([[1, 2, [0, 0, "1"]]]), "face row 1 must be"),
    (_bad([[1, 2, {"x": 0}]]), "face row 1 must be"),
    # Python's JSON reads these; none is a number a replay can use.
    (_bad([[1, 2, None]]).replace("[1, 2,", "[NaN, 2,"), "face row 1 must be"),
    (_bad([[1, 2, None]]).replace("[1, 2,", "[1, Infinity,"), "face row 1 must be"),
    (_bad([[1, 2, [0, 0, 1]]]).replace("[0, 0, 1]", "[0, 0, 1e999]"), "face row 1 must be"),
    (_bad([[1, 2, [0, 0, 1]]]).replace("[0, 0, 1]", f"[0, 0, 1{'0' * 400}]"), "face row 1"),
    (_bad([[1, 2, None]]).replace("[1, 2,", f"[1{'0' * 400}, 2,"), "face row 1 must be"),
]


@pytest.mark.parametrize(("line", "expected"), BAD)
def test_a_damaged_anchors_record_is_one_error_naming_file_and_line(
    tmp_path: Path, line: str, expected: str
) -> None:
    anchors = {"source": "check-1", **GOOD_ROWS}
    folder = hand_made(tmp_path, "good", _records(anchors), overrides=ADAPTIVE).folder
    broken = _with_anchors_line(folder, line, tmp_path / "broken")
    where = "session.jsonl:2: the anchors record"
    with pytest.raises(RecordingError, match=re.escape(where) + ".*" + re.escape(expected)):
        read_recording(broken)
    result = run_cli("replay", broken)
    assert result.code != 0
    assert result.out == ""
    errors = [line for line in result.err.splitlines() if line.strip()]
    assert len(errors) == 1, result.err
    assert where in errors[0]
    assert expected in errors[0]
    assert "Traceback" not in result.err

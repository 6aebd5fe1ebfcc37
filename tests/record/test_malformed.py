"""A recording edited by hand (or damaged) is one line from the command line, naming the
file, the line and the field, never a traceback; older valid recordings still read."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from gazed.record.reader import read_recording, unusable
from tests.support.cli import CliResult, run_cli
from tests.support.live import hand_made

SHOWN = {"event": "shown", "page": 1, "t_us": 0, "transition_us": None, "deadline_us": None}
FRAME = {
    "t_us": 5,
    "seq": 1,
    "yaw_raw": 10.0,
    "pitch_raw": -20.0,
    "yaw_spread": 2.0,
    "pitch_spread": 3.0,
    "eye": [0.0, 0.1, 0.9],
    "yaw": 10.0,
    "pitch": -20.0,
    "x": 0.1,
    "y": -0.2,
    "aoi": "tablet",
    "page": 1,
    "late": False,
}
GOOD: list[tuple[str, dict[str, Any]]] = [
    ("page", SHOWN),
    ("frame", FRAME),
    ("frame", {"t_us": 6, "yaw_raw": None, "pitch_raw": None}),  # no face, older fields
    ("advance", {"page": 1, "t_us": 100, "reason": "timeout"}),
    ("page", {**SHOWN, "page": 2, "t_us": 200, "transition_us": 100}),
]


@pytest.fixture
def good(tmp_path: Path) -> Path:
    return hand_made(tmp_path / "made", "good", GOOD).folder


def _broken(good: Path, tmp_path: Path, line: int, text: str) -> Path:
    """A copy of ``good`` whose line ``line`` (1 is the start) is ``text``."""
    broken = tmp_path / "broken"
    shutil.copytree(good, broken)
    lines = (broken / "session.jsonl").read_text().splitlines()
    lines[line - 1] = text
    (broken / "session.jsonl").write_text("\n".join(lines) + "\n")
    return broken


def _frame(**fields: Any) -> str:
    return json.dumps({"type": "frame", "n": 2, **FRAME, **fields})


def test_a_valid_recording_with_older_frames_reads_and_replays(good: Path) -> None:
    assert len(read_recording(good).frames()) == 2
    result = run_cli("replay", good)
    assert result.code == 0, result.err


@pytest.mark.parametrize(
    ("line", "text", "field"),
    [
        (3, json.dumps({"type": "frame", "n": 2, "yaw_raw": 1.0}), "no integer t_us"),
        (2, json.dumps({"type": "page", "n": 1, "event": "shown", "page": 1}), "no integer t_us"),
        (3, _frame(yaw_raw="10"), "yaw_raw must be null or a finite number"),
        (3, _frame(yaw_raw=True), "yaw_raw must be null or a finite number"),
        (3, _frame(pitch_raw=181.0), "pitch_raw must be null or a finite number within"),
        (3, _frame(yaw_raw=[1.0]), "yaw_raw must be null"),
        (3, _frame().replace('"yaw_raw": 10.0', '"yaw_raw": NaN'), "yaw_raw must be null"),
        (3, _frame().replace('"pitch_raw": -20.0', '"pitch_raw": -1e999'), "pitch_raw must"),
        (3, _frame(pitch_raw=10**400), "pitch_raw must be null"),
        (3, _frame(x="left"), "x must be null or a finite number"),
        (3, _frame(eye=[0.0, 1.0]), "eye must be null or [x, y, z]"),
        (3, _frame(eye=[0.0, 1.0, "z"]), "eye must be null or [x, y, z]"),
        (3, _frame(seq="one"), "no integer seq"),
        (3, _frame(page=1.5), "no integer page"),
        (3, _frame(aoi=["tablet"]), "aoi must be null or a string"),
        (3, _frame(late="no"), "late must be true or false"),
        (
            6,
            json.dumps({"type": "page", "n": 5, **SHOWN, "page": 2, "t_us": 200}),
            "page after the first has no integer transition_us",
        ),
        (
            6,
            json.dumps({"type": "page", "n": 5, **SHOWN, "transition_us": "100"}),
            "no integer transition_us",
        ),
    ],
)
def test_a_malformed_record_is_one_line_naming_file_line_and_field(
    good: Path, tmp_path: Path, line: int, text: str, field: str
) -> None:
    broken = _broken(good, tmp_path, line, text)
    for command in ("replay", "report"):
        if command == "report":
            pytest.importorskip("matplotlib", reason="gazed report needs matplotlib")
        result = (
            run_cli(command, broken, "--out", tmp_path / "out")
            if command == "report"
            else (run_cli(command, broken))
        )
        assert result.code == 2, (command, result.out, result.err)
        (message,) = result.err.splitlines()
        assert f"{broken / 'session.jsonl'}:{line}: " in message
        assert field in message


def test_a_start_record_with_unusable_timeouts_names_them(good: Path, tmp_path: Path) -> None:
    start = json.loads((good / "session.jsonl").read_text().splitlines()[0])
    for timeouts in ([], ["1.5 s"], [0], None, [True]):
        shutil.rmtree(tmp_path / "broken", ignore_errors=True)
        broken = _broken(good, tmp_path, 1, json.dumps({**start, "timeouts_us": timeouts}))
        result = run_cli("replay", broken)
        assert result.code == 2, result.err
        (message,) = result.err.splitlines()
        assert "session.jsonl:1: the start record's timeouts_us must be" in message


_DEEP = "[" * 100_000 + "]" * 100_000
CRAFTED = {
    "nested_too_deep": (
        3,
        '{"type": "frame", "n": 2, "t_us": 5, "x": ' + _DEEP + "}",
        "nested deeper than 32 levels of arrays and objects (allowed: at most 32)",
    ),
    "integer_beyond_int64": (
        3,
        _frame().replace('"t_us": 5', '"t_us": 1' + "0" * 400),
        "t_us is an integer outside int64 (allowed: -2**63 to 2**63-1)",
    ),
    "negative_transition": (
        6,
        json.dumps({"type": "page", "n": 5, **SHOWN, "page": 2, "t_us": 200, "transition_us": -1}),
        "the page record's transition_us must be null or >= 0 (the microseconds from the "
        "previous page's advance)",
    ),
    "lone_surrogate": (
        4,
        _frame().replace('"aoi": "tablet"', '"aoi": "\\ud800"'),
        "aoi is text that UTF-8 cannot encode (a lone surrogate; allowed: UTF-8 text)",
    ),
}


def _every_tool(recording: Path, out: Path) -> dict[str, CliResult]:
    """``replay``, ``report`` and ``tune`` run on ``recording``."""
    results = {
        "replay": run_cli("replay", recording),
        "tune": run_cli("tune", recording, "--n", "1", "--w-e", "1", "--w-d", "1"),
    }
    if importlib.util.find_spec("matplotlib") is not None:
        results["report"] = run_cli("report", recording, "--out", out)
    return results


@pytest.mark.parametrize("case", CRAFTED)
def test_a_crafted_recording_is_refused_in_one_line_by_every_tool(
    good: Path, tmp_path: Path, case: str
) -> None:
    line, text, problem = CRAFTED[case]
    broken = _broken(good, tmp_path, line, text)
    for command, result in _every_tool(broken, tmp_path / "out").items():
        assert result.code == 2, (command, result.err)
        (message,) = result.err.splitlines()
        assert message == f"gazed {command}: {broken / 'session.jsonl'}:{line}: {problem}"


def test_a_lone_surrogate_in_the_participant_is_refused_in_one_line(
    good: Path, tmp_path: Path
) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(good, broken)
    for name in ("meta.json", "session.jsonl"):
        text = (broken / name).read_text()
        (broken / name).write_text(text.replace('"participant": "p"', '"participant": "\\ud800"'))
    for command, result in _every_tool(broken, tmp_path / "out").items():
        assert result.code == 2, (command, result.err)
        (message,) = result.err.splitlines()
        assert message == (
            f"gazed {command}: {broken / 'meta.json'}: participant is text that UTF-8 cannot "
            "encode (a lone surrogate; allowed: UTF-8 text)"
        )


def test_values_at_the_bounds_still_read_and_replay(good: Path, tmp_path: Path) -> None:
    # The extremes of int64, a surrogate pair (valid UTF-8) and a depth of 32 are allowed.
    nested = {"deep": json.loads("[" * 30 + "]" * 30)}
    text = _frame(t_us=2**63 - 1, aoi="\U0001f600", timings_ms=nested)
    broken = _broken(good, tmp_path, 3, text)
    assert read_recording(broken).frames()[0].t_us == 2**63 - 1
    assert run_cli("replay", broken).code == 0


@pytest.mark.parametrize(
    ("value", "problem"),
    [
        ({"a": [{"b": [1, 2**63]}]}, "a[0].b[1] is an integer outside int64"),
        ({"a": -(2**63) - 1}, "a is an integer outside int64"),
        ({"x": float("inf")}, "x is not a finite number"),
        ({"\ud800": 1}, "a field name in the record is text that UTF-8 cannot encode"),
        ({"a\nb": ["\udfff"]}, "['a\\nb'][0] is text that UTF-8 cannot encode"),
    ],
)
def test_a_value_no_recording_holds_is_named_by_its_field(value: Any, problem: str) -> None:
    found = unusable(value)
    assert found is not None
    assert found.startswith(problem)

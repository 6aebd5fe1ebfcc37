"""The command line as a user runs it."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from gazed.cli.replay import example_trace
from tests.support.cli import run_cli
from tests.support.paths import REPO


def test_the_console_script_replays_the_example_by_default() -> None:
    beside = Path(sys.executable).with_name("gazed")
    exe = str(beside) if beside.exists() else shutil.which("gazed")
    assert exe, "the gazed console script is not installed"
    done = subprocess.run([exe, "replay"], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert "replaying the example trace" in done.stderr
    assert "turns: 6, by gaze: 5 (83.3 %)" in done.stdout
    assert "advanced by timeout after 10.000 s" in done.stdout


def test_python_dash_m_works() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "gazed.cli", "replay", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=REPO,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith('{"event": "page", "t": 0.0, "page": 1}')


def test_two_processes_replay_identically(tmp_path: Path) -> None:
    """Same trace, same output, whatever the interpreter's hash seed."""
    trace = tmp_path / "p.csv"
    assert run_cli("simulate", "--seed", "4", "--drop", "0.1", "--out", trace).code == 0
    outputs = []
    for hash_seed in ("1", "2"):
        done = subprocess.run(
            [sys.executable, "-m", "gazed.cli", "replay", str(trace), "--json", "--samples"],
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
            cwd=REPO,
            env={**os.environ, "PYTHONHASHSEED": hash_seed},
        )
        outputs.append(done.stdout)
    assert outputs[0] == outputs[1]
    assert outputs[0].count("\n") > 400


def test_a_reader_that_stops_early_is_not_an_error(tmp_path: Path) -> None:
    trace = tmp_path / "long.csv"
    assert run_cli("simulate", "--pages", "80", "--out", trace).code == 0  # ~600 KB of JSON
    command = [sys.executable, "-m", "gazed.cli", "replay", str(trace), "--json", "--samples"]
    with subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO
    ) as process:
        assert process.stdout is not None
        assert process.stderr is not None
        assert process.stdout.readline().startswith(b'{"event": "sample"')
        process.stdout.close()
        err = process.stderr.read()
        assert process.wait(timeout=120) == 0
    assert b"Traceback" not in err


def test_json_without_samples_has_only_page_state_and_advance() -> None:
    result = run_cli("replay", "--json")
    events = {e["event"] for e in result.json_lines()}
    assert events == {"page", "state", "advance"}
    with_samples = run_cli("replay", "--json", "--samples").json_lines()
    rows = len(example_trace().read_text().splitlines()) - 1
    assert sum(e["event"] == "sample" for e in with_samples) == rows


def test_readable_timeline_with_samples() -> None:
    result = run_cli("replay", "--samples", "--pages", "2")
    assert result.code == 0
    assert "page  event" in result.out
    assert "tablet  (" in result.out
    assert "page 2 ended by" in result.out


def test_overrides_change_the_outcome() -> None:
    strict = run_cli("replay", "--json", "--set", "detector.tau_d=1.0").json_lines()
    assert {e["reason"] for e in strict if e["event"] == "advance"} == {"timeout"}


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["replay", "--pages", "0"], "0 must be from 1 to 1000"),
        (["replay", "--pages", "100000000"], "must be from 1 to 1000"),
        (["simulate", "--out", "-", "--bias-yaw-deg", "nan"], "bias_yaw_deg must be in"),
        (["simulate", "--out", "-", "--rate-hz", "3e6"], "rate_hz must be in"),
        (["simulate", "--out", "/"], "--out /: cannot write the trace"),
        (["replay", "--transition-s", "-1"], "-1 must be a finite number >= 0"),
        (["replay", "--transition-s", "nan"], "must be a finite number >= 0"),
        (["replay", "--bogus"], "unrecognized arguments"),
        (["replay", "--set", "detector.tau_e"], "expected section.key=value"),
        (["nothing"], "invalid choice"),
        (["simulate", "--out", "-", "--drop", "1"], "camera drop must be in [0, 1)"),
        (["simulate", "--out", "-", "--reading-s", "0"], "participant reading_s must be in"),
    ],
)
def test_usage_errors_exit_2_in_one_line(args: list[str], expected: str) -> None:
    result = run_cli(*args)
    assert result.code == 2
    assert expected in result.err
    assert result.err.strip().count("\n") == 0


def test_a_failure_of_the_system_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    """No traceback, and the exit code such failures have always had."""

    def disk_full(config: object) -> str:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("gazed.cli.config.to_toml", disk_full)
    result = run_cli("config")
    assert result.code == 2
    assert result.err == "gazed config: [Errno 28] No space left on device\n"


def test_the_commands_in_their_order() -> None:
    result = run_cli("--help")
    assert result.code == 0
    commands = (
        "replay,export-l2cs,bench,models,mock-robot,run,check,demo,events,control,calibrate,keys,tune,"
        "analyze,report,config,simulate,detect"
    )
    assert "{" + commands + "}" in result.out


def test_the_tagline_says_what_gazed_is() -> None:
    help_text = " ".join(run_cli("--help").out.split())
    tagline = help_text.split(" positional arguments:")[0].split("... ", 1)[1]
    # The service, its console and the tools: not the detection core alone.
    for part in ("the daemon (gazed run)", "console", "gazed demo", "calibrate", "report"):
        assert part in tagline, tagline


def test_missing_trace_exits_2(tmp_path: Path) -> None:
    result = run_cli("replay", tmp_path / "none.csv")
    assert result.code == 2
    assert "cannot read the trace" in result.err


def test_simulate_writes_a_trace_that_replays(tmp_path: Path) -> None:
    out = tmp_path / "sub" / "p.csv"
    assert run_cli("simulate", "--seed", "3", "--out", out, "--pages", "3").code == 0
    assert out.read_text().startswith("t,yaw,pitch\n")
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp file left
    result = run_cli("replay", out, "--pages", "3", "--json")
    assert result.code == 0
    assert sum(e["event"] == "advance" for e in result.json_lines()) == 3


def test_simulate_to_stdout() -> None:
    result = run_cli("simulate", "--out", "-", "--pages", "1", "--never-looks-back")
    assert result.code == 0
    assert result.out.startswith("t,yaw,pitch\n")

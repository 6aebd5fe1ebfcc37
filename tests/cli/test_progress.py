"""The long commands' progress bar: on a terminal (a pseudo-terminal here) and nowhere else,
not in a pipe or a log, nor with --json; and ``tune --trials`` without optuna says so first."""

from __future__ import annotations

import fcntl
import os
import struct
import subprocess
import sys
import termios
import threading
from pathlib import Path

import pytest

from tests.support.cli import run_cli
from tests.support.paths import REPO
from tests.support.recordings import simulated_recordings

POPULATION = ("simulate", "--population", "2", "--pages", "2")
"""Two drawn participants, each run four times (as drawn and unbiased, with either kind)."""


def _gazed(*args: str | Path, terminal: bool, columns: int = 0) -> tuple[int, str, str]:
    """Run ``gazed ARGS`` as a process; stderr on a pseudo-terminal when ``terminal`` (of
    ``columns``: 0, as a fresh one says, or a size), else a pipe. Its exit code, stdout and
    stderr."""
    command = [sys.executable, "-m", "gazed", *map(str, args)]
    if not terminal:
        done = subprocess.run(
            command, cwd=REPO, capture_output=True, text=True, timeout=300, check=False
        )
        return done.returncode, done.stdout, done.stderr
    leader, follower = os.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
    chunks: list[bytes] = []

    def read() -> None:
        while True:
            try:
                chunk = os.read(leader, 4096)
            except OSError:  # the terminal's other end closed (EIO)
                return
            if not chunk:
                return
            chunks.append(chunk)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        process = subprocess.Popen(
            command, cwd=REPO, stdout=subprocess.PIPE, stderr=follower, text=True
        )
        os.close(follower)
        out, _ = process.communicate(timeout=300)
        reader.join(timeout=30)
    finally:
        os.close(leader)
    return process.returncode, out, b"".join(chunks).decode(errors="replace")


def test_a_population_shows_a_bar_on_a_terminal_and_none_elsewhere() -> None:
    code, out, err = _gazed(*POPULATION, terminal=True, columns=100)
    assert code == 0, err
    assert "8/8" in err  # every session, counted
    assert "sessions" in err
    assert "100%" in err
    assert "8/8" not in out  # the report's stdout stays clean for a pipe
    code, out, err = _gazed(*POPULATION, terminal=False)
    assert code == 0, err
    assert "sessions" not in err
    assert "8/8" not in err
    code, out, err = _gazed(*POPULATION, "--json", terminal=True)
    assert code == 0, err
    assert out.startswith("{")
    assert "sessions" not in err
    assert "8/8" not in err


def test_a_report_shows_its_bars_on_a_terminal(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib", reason="gazed report needs matplotlib (gazed[report])")
    simulated_recordings(tmp_path / "recs", count=2)
    code, out, err = _gazed("report", tmp_path / "recs", "--out", tmp_path / "out", terminal=True)
    assert code == 0, err
    assert "recordings read" in err
    assert "timelines drawn" in err
    assert "2/2" in err
    assert "recordings read" not in out
    code, out, err = _gazed(
        "report", tmp_path / "recs", "--out", tmp_path / "again", terminal=False
    )
    assert code == 0, err
    assert "2/2" not in err
    assert "recordings read" not in err
    assert out.startswith("2 sessions, 2 participants\n")


def test_tune_trials_without_optuna_says_so_before_any_work(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna: ImportError
    # No recording at all: the refusal comes before the recordings are read, let alone scored.
    result = run_cli("tune", tmp_path / "none", "--trials", "5")
    assert result.code != 0
    assert result.out == ""
    assert result.err.count("\n") == 1
    assert "--trials needs optuna, the tune extra: pip install 'gazed[tune]'" in result.err
    assert "leave out --trials: the grid alone" in result.err

"""Shared helpers: run the CLI in-process, build traces and configurations."""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterator, Sequence
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import structlog

from gazed.cli import main
from gazed.config import Config, load_config
from gazed.record.trace import parse_trace
from gazed.study.replay import replay_trace

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("GAZED_SHARED", REPO.parent / "shared"))
ASSETS = Path(os.environ.get("GAZED_TEST_ASSETS", SHARED / "assets"))


def asset(name: str) -> Path:
    """A file of the shared test assets; the test is skipped when it is absent."""
    path = ASSETS / name
    if not path.is_file():
        pytest.skip(f"test asset {name} not found in {ASSETS} (set GAZED_TEST_ASSETS)")
    return path


@dataclass
class CliResult:
    code: int
    out: str
    err: str

    def json_lines(self) -> list[dict[str, Any]]:
        return [json.loads(line) for line in self.out.splitlines() if line]


def run_cli(*args: str | Path) -> CliResult:
    """Run ``gazed ARGS`` in this process."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as stop:  # argparse's own exits
            code = int(stop.code or 0)
    return CliResult(code, out.getvalue(), err.getvalue())


def aoi_trace(*pairs: tuple[float, str]) -> list[str]:
    """The lines of a ``t,aoi`` trace."""
    return ["t,aoi", *(f"{t},{aoi}" for t, aoi in pairs)]


def replay_lines(
    lines: Sequence[str], *overrides: str, pages: int = 7, transition_s: float | None = None
) -> list[dict[str, Any]]:
    """Replay trace lines with overrides; the timeline without samples."""
    config = load_config(overrides=overrides)
    transitions = None if transition_s is None else round(transition_s * 1e6)
    result = replay_trace(
        parse_trace(lines, "test"), config, pages=pages, transitions_us=transitions
    )
    return [e for e in result.timeline if e["event"] != "sample"]


def config(*overrides: str) -> Config:
    return load_config(overrides=overrides)


@pytest.fixture
def robot() -> Iterator[Any]:
    """The mock robot on a free loopback port, showing dark frames (a look at its face)."""
    from robot_adapters.mock_robot import MockRobot
    from tests.live import FPS
    from tests.models import FACE_GREY, grey_frames

    mock = MockRobot(grey_frames(FACE_GREY), fps=FPS)
    mock.start("tcp://127.0.0.1:0")
    yield mock
    mock.close()


@pytest.fixture(autouse=True)
def _reset_structlog() -> Iterator[None]:
    yield
    structlog.reset_defaults()

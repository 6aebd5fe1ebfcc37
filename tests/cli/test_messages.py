"""One line that names what is wrong: a missing video, a port in use, every bad key of a
configuration file."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.cli import run_cli


@pytest.mark.needs_qi
@pytest.mark.parametrize("command", ["mock-robot", "demo"])
def test_a_missing_video_is_no_such_file(tmp_path: Path, command: str) -> None:
    missing = tmp_path / "nope.mp4"
    result = run_cli(command, "--video", missing)
    assert result.code != 0
    assert result.err == (
        f"gazed {command}: --video {missing}: no such file (a video file or a folder of "
        ".jpg/.png)\n"
    )


def test_bench_a_missing_video_is_no_such_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.mp4"
    result = run_cli("bench", "--video", missing, "--face", "none")
    assert result.code != 0
    assert result.err.splitlines()[-1] == f"gazed bench: --video {missing}: no such file"

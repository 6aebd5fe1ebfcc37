"""One line that names what is wrong: a missing video, a port in use, every bad key of a
configuration file."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator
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


@pytest.fixture
def held_port() -> Iterator[int]:
    """A loopback port another program listens on."""
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        yield holder.getsockname()[1]


@pytest.mark.needs_qi
@pytest.mark.parametrize("key", ["events.pub", "events.control"])
def test_a_demo_socket_whose_port_is_taken_says_what_to_do(held_port: int, key: str) -> None:
    endpoint = f"tcp://127.0.0.1:{held_port}"
    result = run_cli("demo", "--set", f"{key}={json.dumps(endpoint)}")
    assert result.code == 2
    (line,) = result.err.splitlines()
    assert line.startswith(f"gazed demo: {key} = {endpoint!r}: cannot bind (Address already in use")
    assert line.endswith(
        "; another program holds the port (another gazed run or demo? ss -ltnp names it): "
        f"stop it, or give {key} another port (--set or the configuration file)"
    )


@pytest.mark.needs_qi
def test_a_demo_page_server_whose_port_is_taken_names_its_key(held_port: int) -> None:
    result = run_cli("demo", "--set", f'pages.listen="127.0.0.1:{held_port}"')
    assert result.code == 2
    (line,) = result.err.splitlines()
    assert line.startswith(f"gazed demo: pages.listen = '127.0.0.1:{held_port}': cannot bind (")
    assert line.endswith("; set another port in pages.listen")

"""The commands gazed suggests work as pasted (the path of this gazed's script when its
virtual environment is not active), and ``gazed control`` without a daemon asks where it is."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gazed.service.bus.requests import Request
from tests.support.cli import run_cli
from tests.support.control_server import serving
from tests.support.paths import REPO
from tests.support.streams import free_port

SCRIPT = Path(sys.prefix) / "bin" / "gazed"
RUN_THIS_TREE = (
    f"import sys; sys.path.insert(0, {str(REPO)!r}); from gazed.cli import main; sys.exit(main())"
)

needs_a_venv = pytest.mark.skipif(
    sys.prefix == sys.base_prefix or not SCRIPT.is_file(),
    reason="the tests run from no virtual environment with a gazed script",
)


def suggested(cwd: Path, path: str, keys: Path) -> str:
    """The command ``gazed keys new`` suggests, run from ``cwd`` with this PATH and no
    VIRTUAL_ENV: as a shell that has not activated the environment would run it."""
    env = {k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"}
    env["PATH"] = path
    result = subprocess.run(
        [sys.executable, "-c", RUN_THIS_TREE, "keys", "new", str(keys)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    example = next(line for line in result.stdout.splitlines() if "e.g. " in line)
    return example.split("e.g. ", 1)[1].split(" --key ")[0]


@needs_a_venv
def test_an_inactive_venv_s_commands_name_its_script(tmp_path: Path) -> None:
    bare = "/usr/bin:/bin"
    # Under the working folder, as the README's `.venv/bin/gazed ...` from the clone.
    venv = Path(sys.prefix)
    under = suggested(venv.parent, bare, tmp_path / "a")
    assert under == f"{venv.name}/bin/gazed control status"
    # Elsewhere: the absolute path.
    assert suggested(tmp_path, bare, tmp_path / "b") == f"{SCRIPT} control status"
    # Active (its bin first on PATH): the word the shell finds.
    active = f"{SCRIPT.parent}:{bare}"
    assert suggested(tmp_path, active, tmp_path / "c") == "gazed control status"


def test_control_without_a_daemon_asks_whether_gazed_run_is_there() -> None:
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    result = run_cli("control", "status", "--endpoint", endpoint)
    assert result.code == 1
    assert not result.out
    assert result.err == (
        f"gazed control: {endpoint}: nothing accepted the connection within 3 s: is gazed run "
        "running, and is this its events.control?\n"
    )


def test_control_help_shows_its_default_endpoint() -> None:
    result = run_cli("control", "--help")
    assert "(events.control; default tcp://127.0.0.1:5571)" in " ".join(result.out.split())


class Offsets:
    """A daemon's control handler whose reply holds offsets that are -0.0."""

    async def __call__(self, request: Request) -> dict[str, Any]:
        return {"ok": True, "offset_deg": [-0.0, 1.5], "gain": -0.0, "nested": {"yaw": -0.0}}


async def test_control_prints_no_negative_zero() -> None:
    async with serving(Offsets()) as endpoint:
        result = await asyncio.to_thread(run_cli, "control", "status", "--endpoint", endpoint)
    assert result.code == 0, result.err
    assert result.out == (
        '{"ok": true, "offset_deg": [0.0, 1.5], "gain": 0.0, "nested": {"yaw": 0.0}}\n'
    )

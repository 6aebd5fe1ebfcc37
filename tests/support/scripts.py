"""A Python script run in a child process, for what a test cannot do to its own process
(a file size limit, say), and the result it prints back."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from typing import Any

from tests.support.paths import REPO

RESULT = "RESULT "
"""The start of the line a script prints its result on: ``print("RESULT", json.dumps(...))``."""


def ignore_file_size_signal() -> None:
    """A child's set-up: a write past ``RLIMIT_FSIZE`` fails with EFBIG, as on a full
    disk, instead of killing the process (SIGXFSZ)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def run_result(script: str, *args: str, timeout_s: float = 120.0) -> dict[str, Any]:
    """``script`` run by this interpreter from the repository, with ``args`` and SIGXFSZ
    ignored; the object on its one result line. A script that fails fails the test, with
    the end of what it wrote on stderr."""
    done = subprocess.run(
        [sys.executable, "-c", script, *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=timeout_s,
        preexec_fn=ignore_file_size_signal,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    (line,) = [line for line in done.stdout.splitlines() if line.startswith(RESULT)]
    result: dict[str, Any] = json.loads(line.removeprefix(RESULT))
    return result

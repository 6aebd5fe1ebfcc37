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


IDLE_CONNECTIONS = """
import json, socket, sys, time
port, count = int(sys.argv[1]), int(sys.argv[2])
held = []
for _ in range(count):  # connections that never send a greeting
    try:
        held.append(socket.create_connection(("127.0.0.1", port), timeout=0.5))
    except OSError:
        pass
print(json.dumps({"opened": len(held)}), flush=True)
start, closed = time.monotonic(), 0
for sock in held:
    sock.settimeout(max(0.1, 10 - (time.monotonic() - start)))
    try:
        while sock.recv(4096):  # the server's greeting, then its close
            pass
        closed += 1
    except ConnectionResetError:
        closed += 1
    except OSError:
        pass
print(json.dumps({"closed": closed, "s": round(time.monotonic() - start, 2)}), flush=True)
"""
"""A script (``python -c IDLE_CONNECTIONS PORT COUNT``) that opens ``COUNT`` connections to
``PORT`` on loopback which never send a byte, prints ``{"opened": n}``, then waits up to
10 s for the server to close them and prints ``{"closed": n, "s": seconds}``."""

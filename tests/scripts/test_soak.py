"""``scripts/soak.py`` with tiny numbers: three sessions against the faulty mock robot, the
hostile client running, every target met (the 200-session run is the script's own)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.support.paths import REPO

pytestmark = pytest.mark.needs_qi


def test_three_sessions_meet_every_target() -> None:
    # A process of its own: the soak lowers its RLIMIT_NOFILE, the hard limit too, for good.
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "soak.py"), "--sessions", "3", "--json"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout)
    assert report["started"] == 3
    assert report["nofile"] == 1024
    assert report["ended"] == {"finished": 3}
    assert report["replays"] == {"equal": 3}
    assert report["forged_presses"] == 0
    assert report["marks"]["lost"] == 0
    assert report["console_framing"] == {"refused": 1}
    hostile = report["hostile"]
    assert hostile["forged_tried"] > 0
    assert hostile["oversized_dropped"] > 0
    assert hostile["not_utf8_refused"] > 0
    assert hostile["surrogates_http_400"] > 0
    assert all(
        hostile[f"idle_{name}_opened"] >= 1100 for name in ("pages", "console", "control", "pub")
    )
    assert report["group_signal"]["heard"] == [["started", None], ["ended", "shutdown"]]
    assert report["failures"] == []

"""examples/experiment.py, run as a user runs it, against a daemon on the mock robot: its
calibration checks, its counterbalanced sessions run to their end, its marks, what it
prints and the recordings it leaves."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path
from typing import Any

import pytest

from gazed.record.reader import read_recording
from gazed.record.schema import Kind
from gazed.service.daemon import Daemon
from tests.support.live import live_config, participant, running
from tests.support.paths import REPO

pytestmark = pytest.mark.needs_qi


async def presser(daemon: Daemon) -> None:
    """The participant of a button session: presses Done on each page a moment after it
    is shown (the tablet's button, as the robot's tablet would)."""
    while True:
        session = daemon.session
        if session is not None and session.mode.value == "button" and session.sequence.active:
            await asyncio.sleep(1.5)
            if session.sequence.active:
                session.press(session.sequence.page)
        await asyncio.sleep(0.05)


async def test_the_experiment_runs_every_participant_in_both_orders(
    tmp_path: Path, robot: Any
) -> None:
    config = live_config(
        tmp_path, robot.url, 2, "calibration.settle_s=0.2", "calibration.collect_s=0.5"
    )
    daemon = Daemon(config)
    async with running(daemon):
        helpers = [
            asyncio.create_task(participant(robot, {})),
            asyncio.create_task(presser(daemon)),
        ]
        try:
            process = await asyncio.create_subprocess_exec(
                sys.executable,
                "examples/experiment.py",
                "--events",
                daemon.publisher.endpoint,
                "--control",
                daemon.control.endpoint,
                "--participants",
                "2",
                "--marks-at",
                "1.0",
                cwd=REPO,
                stdin=asyncio.subprocess.DEVNULL,
                stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.PIPE,
            )
            out, err = await asyncio.wait_for(process.communicate(), 240)
        finally:
            for helper in helpers:
                helper.cancel()
    lines = out.decode().splitlines()
    assert process.returncode == 0, err.decode()[-3000:]
    assert lines[-1] == "experiment: 2 participants done"
    ends = [line for line in lines if ": ended (" in line]
    assert ends == [
        "p01 gaze: ended (finished)",
        "p01 button: ended (finished)",
        "p02 button: ended (finished)",
        "p02 gaze: ended (finished)",
    ]
    assert sum(line.startswith("p0") and ": calibration " in line for line in lines) == 2
    assert any("marked (at 1 s)" in line for line in lines)
    sessions = sorted(
        (
            read_recording(f)
            for f in (tmp_path / "recordings").iterdir()
            if (f / "session.jsonl").exists()
        ),
        key=lambda r: r.folder.name,
    )
    started = [r.of(Kind.START)[0] for r in sessions]
    assert [(s["participant"], s["condition"]) for s in started] == [
        ("p01", "gaze"),
        ("p01", "button"),
        ("p02", "button"),
        ("p02", "gaze"),
    ]
    labels = [m.get("label") for r in sessions for m in r.of(Kind.MARK)]
    assert set(labels) == {"at 1 s"}

"""The webcam is opened before the daemon says "ready", and a camera that is not there is
one line that says how to find and permit a video device."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from gazed.config import to_toml
from robot_adapters.base import AdapterError
from robot_adapters.settings import RobotSettings
from robot_adapters.webcam import WebcamAdapter
from tests.support.live import live_config
from tests.support.paths import REPO
from tests.support.streams import take

HINTS = (
    "ls /dev/video*",
    "v4l2-ctl --list-devices",
    "sudo usermod -aG video $USER",
    "--device /dev/video0",
)


def absent_index() -> str:
    """A device index with no /dev/video device behind it on this machine."""
    return next(str(n) for n in range(63, 1000) if not Path(f"/dev/video{n}").exists())


def test_a_camera_that_is_not_there_stops_gazed_run_in_one_line(tmp_path: Path) -> None:
    index = absent_index()
    config = live_config(tmp_path, "tcp://127.0.0.1:1", 1, "robot.adapter=webcam")
    path = tmp_path / "gazed.toml"
    path.write_text(to_toml(config))
    camera = f"robot.camera={json.dumps(index)}"
    done = subprocess.run(
        [sys.executable, "-m", "gazed.cli", "run", "--config", str(path), "--set", camera],
        check=False,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode != 0
    assert "Traceback" not in done.stderr, done.stderr
    assert '"ready"' not in done.stderr, done.stderr  # it failed before saying it serves
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"gazed run: robot.camera = '{index}' cannot be opened: no camera at ")
    for hint in HINTS:
        assert hint in last, last
    # OpenCV's own warnings ("can't open camera by index") are not printed beside it.
    assert "VIDEOIO" not in done.stderr, done.stderr


def test_a_missing_file_is_said_as_one() -> None:
    with pytest.raises(AdapterError, match="cannot be opened: no such file") as raised:
        WebcamAdapter.from_settings(RobotSettings(camera="no/such/video.mp4"))
    assert "\n" not in str(raised.value)


async def test_the_camera_is_opened_when_the_adapter_is_built(tmp_path: Path) -> None:
    video = tmp_path / "camera.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (64, 48))
    for k in range(20):
        writer.write(np.full((48, 64, 3), 10 * k, np.uint8))
    writer.release()
    adapter = WebcamAdapter.from_settings(RobotSettings(camera=str(video)))
    # Gone from the folder: only a capture opened already can still read it.
    video.unlink()
    try:
        await adapter.connect()
        # One frame: on a loaded machine the capture thread may reach the file's end
        # before a second is taken, and the newest frame wins.
        frames = await take(adapter.frames(), 1)
    finally:
        await adapter.close()
    assert len(frames) == 1
    assert frames[0].image.shape == (48, 64, 3)

"""The Pepper adapter end to end over real qi, against the mock robot on loopback."""

from __future__ import annotations

import asyncio
import json
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from robot_adapters.base import AdapterError
from robot_adapters.mock_robot import Faults, MockRobot
from robot_adapters.pepper import PepperAdapter, decode_image
from tests.support.streams import free_port, take, until

pytestmark = pytest.mark.needs_qi


def _frames(count: int = 8) -> list[np.ndarray]:
    frames = []
    for i in range(count):
        image = np.zeros((480, 640, 3), np.uint8)
        image[:, :320, 2] = 255  # the left half is red (BGR)
        image[0, 0, 1] = i  # tells the frames apart
        frames.append(image)
    return frames


@pytest.fixture
def robot() -> Iterator[MockRobot]:
    mock = MockRobot(_frames(), fps=20.0)
    mock.start()
    yield mock
    mock.close()


@pytest.mark.parametrize("space", ["bgr", "rgb"])
async def test_frames_arrive_with_size_colour_and_robot_timestamps(
    robot: MockRobot, space: str
) -> None:
    adapter = PepperAdapter(robot.url, fps=20, color_space=space)
    await adapter.connect()
    try:
        frames = await take(adapter.frames(), 4)
    finally:
        await adapter.close()
    for frame in frames:
        assert frame.image.shape == (480, 640, 3)
        assert frame.image[240, 100, 2] == 255  # red stays in BGR's last channel
        assert frame.image[240, 100, 0] == 0
    stamps = [f.t_capture_s for f in frames]
    assert stamps == sorted(stamps)
    assert len(set(stamps)) == len(stamps)
    assert abs(stamps[0] - time.time()) < 5  # the robot's clock, not a frame index
    subscribe = robot.log.named("subscribeCamera")[-1]["args"]
    assert subscribe[1:] == [0, 2, 13 if space == "bgr" else 11, 20]  # top camera, VGA


async def test_pages_and_speech_reach_the_robot_and_close_unsubscribes(robot: MockRobot) -> None:
    adapter = PepperAdapter(robot.url)
    await adapter.connect()
    await adapter.show_page("http://192.168.1.10:8080/pages/2.html")
    await adapter.say("Here are their names and photos.")
    await adapter.close()
    await adapter.close()  # safe twice
    assert robot.log.named("showWebview")[0]["args"] == ["http://192.168.1.10:8080/pages/2.html"]
    assert robot.log.named("say")[0]["args"] == ["Here are their names and photos."]
    handle = robot.log.named("unsubscribe")[-1]["args"][0]
    assert handle.startswith("gazed")
    assert not adapter.health().connected


async def test_stale_subscriptions_are_cleaned(robot: MockRobot) -> None:
    video = robot.services["ALVideoDevice"]
    for _ in range(6):  # a crashed run left the name full
        video.subscribeCamera("gazed", 0, 2, 13, 10)
    adapter = PepperAdapter(robot.url)
    await adapter.connect()
    await adapter.close()
    assert len(robot.log.named("unsubscribe")) >= 6


async def test_an_unreachable_robot_is_a_clear_error_after_the_timeout() -> None:
    port = free_port()
    adapter = PepperAdapter(f"tcp://127.0.0.1:{port}", connect_timeout_s=0.5)
    # The bound is the adapter's own; the outer one only keeps a hang from hanging the suite.
    with pytest.raises(AdapterError, match=r"no NAOqi answered within 0\.5 s"):
        async with asyncio.timeout(30):
            await adapter.connect()
    await adapter.close()


async def test_wrong_size_images_are_dropped_and_counted() -> None:
    mock = MockRobot(_frames(), fps=20.0, faults=Faults(wrong_size=True))
    mock.start()
    adapter = PepperAdapter(mock.url, fps=20)
    try:
        await adapter.connect()
        await until(lambda: adapter.health().frames_rejected >= 3)
        assert adapter.health().frames_received == 0
    finally:
        await adapter.close()
        mock.close()


async def test_frames_resume_after_the_robot_restarts() -> None:
    first = MockRobot(_frames(), fps=20.0)
    url = first.start()
    adapter = PepperAdapter(url, fps=20)
    await adapter.connect()
    stream = adapter.frames()
    try:
        await take(stream, 2)
        first.close()  # the robot goes away
        await until(lambda: not adapter.health().connected)
        second = MockRobot(_frames(), fps=20.0)
        second.start(url)  # back, at the same address
        try:
            await take(stream, 2, timeout=10.0)
            assert adapter.health().connected
            # A rebooted robot moves again: the head is held anew after the reconnect.
            assert ["disabled"] in [c["args"] for c in second.log.named("setState")]
        finally:
            await adapter.close()
            second.close()
    finally:
        await adapter.close()


def test_decode_image_accepts_every_buffer_type() -> None:
    raw = bytes(range(6))
    for data in (raw, bytearray(raw), memoryview(raw)):
        image, stamp = decode_image([2, 1, 3, 13, 5, 250_000, data, 0, 0.0, 0.0, 0.0, 0.0])
        assert image.shape == (1, 2, 3)
        assert stamp == 5.25
    rgb, _ = decode_image((2, 1, 3, 11, 0, 0, raw))
    assert rgb[0, 0].tolist() == [2, 1, 0]  # RGB turned into BGR
    with pytest.raises(ValueError, match="does not match 4x1x3"):
        decode_image((4, 1, 3, 13, 0, 0, raw))
    with pytest.raises(ValueError, match="colour space 9"):
        decode_image((2, 1, 3, 9, 0, 0, raw))
    with pytest.raises(ValueError, match="not the image layout"):
        decode_image(None)


def test_the_mock_robot_command_serves_logs_and_stops_cleanly(tmp_path: Path) -> None:
    import subprocess
    import sys

    import cv2

    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(_frames(3)):
        cv2.imwrite(str(folder / f"{i}.png"), frame)
    port = free_port()
    calls = tmp_path / "calls.jsonl"
    url = f"tcp://127.0.0.1:{port}"
    command = [sys.executable, "-m", "gazed.cli", "mock-robot", "--listen", url]
    command += ["--video", str(folder), "--log", str(calls), "--seconds-per-word", "0"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # until the robot listens
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                    break
            except OSError:
                time.sleep(0.1)

        async def use() -> None:
            adapter = PepperAdapter(url)
            await adapter.connect()
            await adapter.show_page("http://127.0.0.1:8080/pages/1.html")
            await adapter.close()

        asyncio.run(use())
    finally:
        process.terminate()
        out, err = process.communicate(timeout=30)
    assert process.returncode == 0, err.decode()[-2000:]
    # libqi's own notices (no Application, each service registered) are not the mock's.
    assert b"qi.path.sdklayout" not in out + err
    assert b"qimessaging" not in out + err
    lines = [json.loads(line) for line in calls.read_text().splitlines()]
    assert {"showWebview", "subscribeCamera", "unsubscribe"} <= {c["method"] for c in lines}


async def test_the_robot_is_kept_still_and_restored(robot: MockRobot) -> None:
    adapter = PepperAdapter(robot.url, head=(0.0, -0.2))
    await adapter.connect()
    await adapter.close()
    states = [c["args"] for c in robot.log.named("setState")]
    assert states == [["disabled"], ["solitary"]]  # stopped, then its previous state
    assert robot.log.named("pauseAwareness")
    assert robot.log.named("resumeAwareness")
    (angles,) = robot.log.named("setAngles")
    assert angles["args"][0] == ["HeadYaw", "HeadPitch"]
    assert angles["args"][1] == pytest.approx([0.0, -0.2])
    stiffness = [c["args"] for c in robot.log.named("setStiffnesses")]
    assert stiffness == [["Head", 1.0], ["Head", 0.0]]  # held, then as it was
    assert robot.log.named("turnScreenOn")[0]["args"] == [True]  # the tablet kept awake


async def test_stalled_frames_are_repeats_and_are_dropped() -> None:
    mock = MockRobot(_frames(), fps=20.0, faults=Faults(stall_after_s=0.0))
    mock.start()
    adapter = PepperAdapter(mock.url, fps=20)
    try:
        await adapter.connect()
        await until(lambda: adapter.health().frames_rejected >= 3)
        assert adapter.health().frames_received == 1  # the one frame, then only repeats
    finally:
        await adapter.close()
        mock.close()


async def test_pages_and_speech_while_the_robot_is_away_are_one_line_errors() -> None:
    mock = MockRobot(_frames(), fps=20.0)
    mock.start()
    adapter = PepperAdapter(mock.url, fps=20, connect_timeout_s=0.3)
    try:
        await adapter.connect()
        mock.close()
        await until(lambda: not adapter.health().connected)
        with pytest.raises(AdapterError, match="not connected") as caught:
            await adapter.show_page("http://127.0.0.1/pages/1.html")
        assert "\n" not in str(caught.value)
        with pytest.raises(AdapterError):
            await adapter.say("Hello")
    finally:
        await asyncio.wait_for(adapter.close(), 10.0)  # bounded, also while reconnecting


async def test_a_robot_that_closes_is_reported_lost() -> None:
    mock = MockRobot(_frames(), fps=20.0, faults=Faults(close_after_s=0.3))
    mock.start()
    adapter = PepperAdapter(mock.url, fps=20, connect_timeout_s=0.5)
    try:
        await adapter.connect()
        assert adapter.health().connected
        await until(lambda: not adapter.health().connected)
    finally:
        await adapter.close()
        mock.close()

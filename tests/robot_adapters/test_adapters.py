"""One contract for every adapter that runs here, and each adapter's own rules."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import cast

import cv2
import numpy as np
import pytest
import structlog

from gazed.config import load_config
from gazed.errors import ConfigError
from gazed.registry import resolve
from gazed.service.robot import adapter_from_config
from robot_adapters import ADAPTERS as NAMED
from robot_adapters.base import AdapterError, AdapterKind, FrameGate, RobotAdapter
from robot_adapters.file import FileAdapter
from robot_adapters.settings import RobotSettings
from robot_adapters.webcam import WebcamAdapter
from tests.support.paths import ASSETS
from tests.support.streams import take

FRAMES = 30


def _video(folder: Path, frames: int = FRAMES, size: tuple[int, int] = (64, 48)) -> Path:
    """The shared classroom clip when present, else a generated MJPG clip at 25 fps."""
    shared = ASSETS / "faces_classroom_640x480.mp4"
    if shared.is_file() and frames == FRAMES:
        return shared
    path = folder / "generated.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 25.0, size)
    for i in range(frames):
        image = np.full((size[1], size[0], 3), (i * 8) % 256, np.uint8)
        image[:, : size[0] // 2, 2] = 255  # a red left half: the colour order shows
        writer.write(image)
    writer.release()
    return path


def _folder(folder: Path, frames: int = 5) -> Path:
    images = folder / "images"
    images.mkdir()
    for i in range(frames):
        cv2.imwrite(str(images / f"{i:03d}.png"), np.full((48, 64, 3), i * 40, np.uint8))
    return images


def _pepper(tmp: Path, stack: contextlib.ExitStack) -> RobotAdapter:
    """Pepper over real qi, against the mock robot serving the same video."""
    from robot_adapters.mock_robot import MockRobot, load_frames
    from robot_adapters.pepper import PepperAdapter

    robot = MockRobot(load_frames(_video(tmp), limit=40), fps=20.0)
    url = robot.start()
    stack.callback(robot.close)
    return PepperAdapter(url, fps=20)


ADAPTERS: dict[str, Callable[[Path, contextlib.ExitStack], RobotAdapter]] = {
    "file-video": lambda tmp, _: FileAdapter(_video(tmp), pace="fast"),
    "file-folder": lambda tmp, _: FileAdapter(_folder(tmp), pace="fixed", rate_hz=100.0),
    "webcam-path": lambda tmp, _: WebcamAdapter(str(_video(tmp))),
    "pepper-mock": _pepper,
}


@pytest.fixture
def stack() -> Iterator[contextlib.ExitStack]:
    with contextlib.ExitStack() as cleanup:
        yield cleanup


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(name, marks=pytest.mark.needs_qi) if name.startswith("pepper") else name
        for name in sorted(ADAPTERS)
    ],
)
async def test_the_adapter_contract(name: str, tmp_path: Path, stack: contextlib.ExitStack) -> None:
    adapter = ADAPTERS[name](tmp_path, stack)
    # Only a robot on the network (one a check probes first) keeps its own (steppable)
    # clock and is worth waiting for.
    kind = cast("AdapterKind", type(adapter))  # each is (test_descriptions.py)
    on_the_network = kind.describe(RobotSettings()).probe is not None
    assert adapter.own_clock is adapter.comes_back is on_the_network
    await adapter.connect()
    try:
        frames = await take(adapter.frames(), 3)
        for frame in frames:
            assert frame.image.dtype == np.uint8
            assert frame.image.ndim == 3
            assert frame.image.shape[2] == 3
        assert all(b.t_capture_s > a.t_capture_s for a, b in itertools.pairwise(frames))
        assert all(b.seq > a.seq for a, b in itertools.pairwise(frames))
        health = adapter.health()
        assert health.connected
        assert health.frames_received >= 3
        # A polled camera can be asked again before it has a new frame (a loaded machine):
        # that repeat is rejected, never handed on (naoqi.md, "Frames that repeat"); the
        # other adapters never reject.
        if not on_the_network:
            assert health.frames_rejected == 0
        await adapter.show_page("http://127.0.0.1:8080/pages/1.html")
        await adapter.say("Here are their names and photos.")
    finally:
        await adapter.close()
        await adapter.close()  # safe twice
    assert not adapter.health().connected


async def test_file_times_are_the_frame_index_over_the_rate(tmp_path: Path) -> None:
    adapter = FileAdapter(_video(tmp_path, frames=10), pace="fixed", rate_hz=200.0)
    await adapter.connect()
    frames = [f async for f in adapter.frames()]  # the end of the file ends the stream
    await adapter.close()
    assert [f.t_capture_s for f in frames] == [i / 200.0 for i in range(10)]
    assert [f.seq for f in frames] == list(range(10))
    assert frames[0].image[0, 0, 2] > 200  # red stays in the last (R) channel of BGR


async def test_file_paces_at_its_own_rate(tmp_path: Path) -> None:
    adapter = FileAdapter(_video(tmp_path, frames=6), pace="source")
    await adapter.connect()
    start = asyncio.get_running_loop().time()
    frames = [f async for f in adapter.frames()]
    elapsed = asyncio.get_running_loop().time() - start
    await adapter.close()
    assert frames[-1].t_capture_s == pytest.approx(5 / 25.0)
    assert elapsed >= 5 / 25.0 * 0.9  # paced, not as fast as possible


async def test_file_loops_and_resizes(tmp_path: Path) -> None:
    adapter = FileAdapter(_video(tmp_path, frames=4), pace="fast", loop=True, resize=True)
    await adapter.connect()
    frames = await take(adapter.frames(), 10)
    await adapter.close()
    assert frames[-1].t_capture_s == pytest.approx(9 / 25.0)  # times go on across the loop
    assert all(f.image.shape == (480, 640, 3) for f in frames)


async def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(AdapterError, match="no such file or folder"):
        await FileAdapter(tmp_path / "absent.mp4").connect()
    (tmp_path / "empty").mkdir()
    with pytest.raises(AdapterError, match="a folder with no images"):
        await FileAdapter(tmp_path / "empty").connect()
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video")
    with pytest.raises(AdapterError, match="cannot be opened as a video"):
        await FileAdapter(junk).connect()
    with pytest.raises(AdapterError, match=r"robot\.video is empty"):
        adapter_from_config(load_config())


async def test_close_ends_a_paced_stream(tmp_path: Path) -> None:
    adapter = FileAdapter(_video(tmp_path, frames=50), pace="fixed", rate_hz=2.0)
    await adapter.connect()
    stream = adapter.frames()
    first = await take(stream, 1)
    closing = asyncio.create_task(adapter.close())
    rest = await take(stream, 50, timeout=10.0)  # ends early: the stream stops on close
    await asyncio.wait_for(closing, 10.0)
    assert len(first) == 1
    assert len(rest) <= 1


async def test_the_webcam_hands_on_the_newest_frame(tmp_path: Path) -> None:
    adapter = WebcamAdapter(str(_video(tmp_path, frames=40)))
    await adapter.connect()
    seen = []
    async for frame in adapter.frames():
        seen.append(frame)
        await asyncio.sleep(0.2)  # a slow consumer: 5 frames arrive meanwhile
        if len(seen) == 4:
            break
    await adapter.close()
    gaps = [b.t_capture_s - a.t_capture_s for a, b in itertools.pairwise(seen)]
    assert min(gaps) > 0.1  # stale frames were skipped, not queued


async def test_an_unopenable_webcam(tmp_path: Path) -> None:
    with pytest.raises(AdapterError, match="cannot be opened"):
        await WebcamAdapter(str(tmp_path / "nothing")).connect()


def test_the_frame_gate_rejects_bad_sizes_and_repeats() -> None:
    gate = FrameGate("test", size=(640, 480))
    good = np.zeros((480, 640, 3), np.uint8)
    with structlog.testing.capture_logs() as logs:
        assert gate.check(good, 0.0) is None
        assert (
            gate.check(np.zeros((240, 320, 3), np.uint8), 0.1) == "size 320x240, expected 640x480"
        )
        assert gate.check(np.zeros((240, 320, 3), np.uint8), 0.2) is not None
        assert gate.check(good, 0.0) == "repeated capture time"
        assert gate.check(np.zeros((480, 640), np.uint8), 0.3) is not None
        assert gate.check(good, 0.4) is None
    assert (gate.received, gate.rejected) == (2, 4)
    reasons = [entry["reason"] for entry in logs]
    assert reasons.count("size 320x240, expected 640x480") == 1  # once per burst


async def test_adapters_are_chosen_by_name(tmp_path: Path) -> None:
    # The webcam opens its camera when it is built: a video stands in for one.
    camera = f"robot.camera={json.dumps(str(_video(tmp_path)))}"
    webcam = adapter_from_config(load_config(overrides=["robot.adapter=webcam", camera]))
    assert isinstance(webcam, WebcamAdapter)
    await webcam.close()
    from robot_adapters.pepper import PepperAdapter  # qi itself loads only on connect

    pepper = adapter_from_config(load_config(overrides=["robot.adapter=pepper"]))
    assert isinstance(pepper, PepperAdapter)


def test_an_unknown_name_is_one_error_naming_what_is_available() -> None:
    assert resolve(NAMED, "file", "robot.adapter") is FileAdapter
    with pytest.raises(
        ConfigError,
        match=r"^robot\.adapter = 'nao' is not available; available: "
        r"file, pepper, webcam$",
    ):
        resolve(NAMED, "nao", "robot.adapter")


def test_the_adapters_load_nothing_of_gazed() -> None:
    modules = "robot_adapters.file, robot_adapters.webcam, robot_adapters.pepper"
    script = (
        f"import sys, {modules}; print(sorted(m for m in sys.modules if m.startswith('gazed')))"
    )
    loaded = subprocess.run([sys.executable, "-c", script], capture_output=True, check=True)
    assert loaded.stdout.decode().strip() == "[]"


async def test_retried_calls_again_after_each_adapter_error_with_the_backoff(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import robot_adapters.base
    from robot_adapters.base import retried

    waits: list[float] = []

    async def no_wait(seconds: float) -> None:
        waits.append(seconds)

    monkeypatch.setattr(robot_adapters.base, "asyncio", SimpleNamespace(sleep=no_wait))
    failures = iter(range(3))

    async def flaky() -> str:
        if next(failures, None) is not None:
            raise AdapterError("robot away")
        return "answered"

    assert await retried(flaky, (0.5, 1.0), "flaky") == "answered"
    assert waits == [0.5, 1.0, 1.0]  # the last delay from then on

    async def broken() -> None:
        raise ValueError("not an adapter error")

    with pytest.raises(ValueError, match="not an adapter error"):
        await retried(broken, (0.01,), "broken")


def test_the_mock_robots_call_log_keeps_the_latest_calls_and_writes_them_all() -> None:
    import io

    from robot_adapters.call_log import KEPT_CALLS, CallLog

    out = io.StringIO()
    log = CallLog(out)
    for k in range(KEPT_CALLS + 50):  # a long soak: the camera read at every frame
        log("ALVideoDevice", "getImageRemote", k)
    assert log.total == KEPT_CALLS + 50
    assert [c["args"] for c in log.calls[:2]] == [[50], [51]]  # the latest, oldest first
    assert len(log.calls) == KEPT_CALLS
    assert len(log.named("getImageRemote")) == KEPT_CALLS
    assert len(out.getvalue().splitlines()) == KEPT_CALLS + 50  # the file has every call
    # Polled by the count: only what came meanwhile, and what is no longer kept is skipped.
    log("ALTextToSpeech", "say", "hello")
    new, seen = log.since(KEPT_CALLS + 50)
    assert ([c["method"] for c in new], seen) == (["say"], KEPT_CALLS + 51)
    assert log.since(seen) == ([], seen)
    assert len(log.since(0)[0]) == KEPT_CALLS

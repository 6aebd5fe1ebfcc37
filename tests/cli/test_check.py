"""``gazed check`` against real parts on loopback: the mock robot over qi (whose tablet
fetches what it is shown, as a real one does), a plain TCP server that is not NAOqi, a
free port where nothing answers, the page server, model files the tests make."""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from gazed.checksum import sha256_of
from gazed.config import to_toml
from robot_adapters.mock_robot import MockRobot
from tests.support.cli import CliResult, run_cli
from tests.support.live import FPS, live_config
from tests.support.models import FACE_GREY, grey_frames
from tests.support.paths import asset
from tests.support.streams import free_port

pytestmark = pytest.mark.needs_qi

CHECKS = (
    "configuration",
    "scenario",
    "gaze model",
    "inference rate",
    "face model",
    "recording folder",
    "robot",
    "camera frame",
    "face in the frame",
    "tablet",
)


def lines(result: CliResult) -> dict[str, str]:
    """Each check's status word, by name; every line is one of ok, FAIL, warn, skip or
    next."""
    found: dict[str, str] = {}
    for line in result.out.splitlines():
        status, _, rest = line.strip().partition(" ")
        assert status in {"ok", "FAIL", "warn", "skip", "next:"}, line
        if status != "next:":
            found[rest.strip().split(":")[0]] = status
    return found


@pytest.fixture
def tablet_robot() -> Iterator[MockRobot]:
    """The mock robot whose tablet loads each page it is shown."""
    mock = MockRobot(grey_frames(FACE_GREY), fps=FPS, tablet_loads=True)
    mock.start("tcp://127.0.0.1:0")
    yield mock
    mock.close()


def config_file(tmp_path: Path, robot_url: str, *extra: str) -> Path:
    path = tmp_path / "gazed.toml"
    path.write_text(to_toml(live_config(tmp_path, robot_url, 1, "recording.min_free_mb=0", *extra)))
    return path


async def check(path: Path, *sets: str) -> CliResult:
    arguments = ["check", "--config", str(path)]
    for setting in sets:
        arguments += ["--set", setting]
    return await asyncio.to_thread(run_cli, *arguments)


async def test_everything_passes_with_the_mock_robot(
    tmp_path: Path, tablet_robot: MockRobot
) -> None:
    result = await check(config_file(tmp_path, tablet_robot.url))
    assert result.code == 0, result.out + result.err
    found = lines(result)
    assert list(found) == list(CHECKS)
    skipped = {"face model", "face in the frame"}  # face.detector = "none"
    assert found == {name: "skip" if name in skipped else "ok" for name in CHECKS}
    assert "ok    camera frame: 640x480" in result.out
    assert "not pinned: put it in model.sha256" in result.out
    assert "/{key}/check" in result.out  # the tablet's request arrived, its key not shown
    loaded = tablet_robot.log.named("loaded")
    assert [call["args"][1] for call in loaded if call["args"][0].endswith("/check")] == [200]
    assert result.err == ""


async def test_a_model_slower_than_model_min_fps_is_a_warning_with_its_remedy(
    tmp_path: Path, tablet_robot: MockRobot
) -> None:
    # No model runs a billion inferences a second: the warning, whatever the machine.
    result = await check(config_file(tmp_path, tablet_robot.url), "model.min_fps=1e9")
    assert result.code == 0, result.out + result.err  # a warning fails nothing
    assert lines(result)["inference rate"] == "warn"
    warned = result.out.split("warn  inference rate: ")[1].splitlines()
    assert " inferences/s of the model alone on CPUExecutionProvider (" in warned[0]
    assert warned[0].endswith(
        "below model.min_fps = 1e+09: the detector's windows will hold few samples, and the "
        "face detector takes its share of each frame too"
    )
    assert warned[1].startswith("      next: an int8 model (scripts/quantize_int8.py, exact")


async def test_a_tablet_that_cannot_reach_the_laptop_fails(tmp_path: Path, robot: Any) -> None:
    result = await check(config_file(tmp_path, robot.url))  # its tablet loads nothing
    assert result.code == 1
    assert lines(result)["tablet"] == "FAIL"
    assert "the tablet did not load" in result.out
    assert "pages.listen" in result.out.split("FAIL  tablet")[1]


async def test_nothing_answering_is_told_from_something_that_is_not_naoqi(
    tmp_path: Path,
) -> None:
    nothing = await check(config_file(tmp_path, f"tcp://127.0.0.1:{free_port()}"))
    assert nothing.code == 1
    assert "FAIL  robot: nothing answers at 127.0.0.1:" in nothing.out
    assert [lines(nothing)[k] for k in CHECKS[-3:]] == ["skip"] * 3
    with not_naoqi() as port:
        other = await check(config_file(tmp_path, f"tcp://127.0.0.1:{port}"))
    assert other.code == 1
    assert f"FAIL  robot: something answers at tcp://127.0.0.1:{port}, but not as NAOqi" in (
        other.out
    )
    assert "[W]" not in other.err  # qi's own warnings are said in the check's words


async def test_every_check_runs_past_a_failure_and_the_exit_says_so(
    tmp_path: Path, tablet_robot: MockRobot
) -> None:
    path = config_file(tmp_path, tablet_robot.url)
    missing = f"model.path={json.dumps(str(tmp_path / 'none.onnx'))}"
    wrong = 'model.sha256="' + "0" * 64 + '"'
    full = f"recording.min_free_mb={2**40}"
    result = await check(path, missing, full)
    found = lines(result)
    assert (found["gaze model"], found["recording folder"]) == ("FAIL", "FAIL")
    assert found["inference rate"] == "skip"
    assert (found["robot"], found["camera frame"], found["tablet"]) == ("ok", "ok", "ok")
    assert result.code == 1
    assert result.out.count("      next: ") == 2
    # The export it suggests writes the file model.path names, not a placeholder.
    export = next(line for line in result.out.splitlines() if "export-l2cs" in line)
    assert export.endswith(
        f"export-l2cs L2CSNet_gaze360.pkl {tmp_path / 'none.onnx'} (docs/pepper.md, step 1)"
    )
    pinned = await check(path, wrong)
    assert "sha256 is " in pinned.out
    assert pinned.code == 1
    right = f'model.sha256="{sha256_of(tmp_path / "brightness.onnx")}"'
    assert "(pinned by model.sha256)" in (await check(path, right)).out
    bad = await check(path, "scenario.timeout_s=-1", "detector.tau_e=7")
    assert bad.code == 2
    assert bad.out.startswith("FAIL  configuration: ")
    # Every bad key, a FAIL line each, then the one next step.
    assert [line.split(": ")[1] for line in bad.out.splitlines()[:2]] == [
        "--set",
        "--set",
    ]
    assert "scenario.timeout_s = -1" in bad.out.splitlines()[0]
    assert "detector.tau_e = 7" in bad.out.splitlines()[1]
    assert bad.out.splitlines()[2].startswith("      next: fix what the line names (")


async def test_a_face_is_found_in_a_real_camera_frame(tmp_path: Path) -> None:
    from robot_adapters.mock_robot import load_frames

    yunet = asset("face_detection_yunet.onnx")
    # Its tablet loads the check's page: the check does not wait out the tablet's 10 s.
    mock = MockRobot(
        load_frames(asset("faces_classroom_640x480.mp4"), 3), fps=FPS, tablet_loads=True
    )
    url = mock.start("tcp://127.0.0.1:0")
    try:
        result = await check(
            config_file(tmp_path, url),
            'face.detector="yunet"',
            f"face.model_path={json.dumps(str(yunet))}",
        )
    finally:
        mock.close()
    assert lines(result)["face model"] == "ok"
    assert lines(result)["face in the frame"] == "ok", result.out


@contextlib.contextmanager
def not_naoqi() -> Iterator[int]:
    """A TCP server on a free port that answers every connection with bytes that are not
    NAOqi's (as a web server or another service at the robot's address would); yields
    its port."""
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(0.1)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            try:
                client, _ = server.accept()
            except TimeoutError:
                continue
            with client:
                client.sendall(b"HTTP/1.0 400 Bad Request\r\n\r\n" * 4)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield server.getsockname()[1]
    finally:
        stop.set()
        thread.join(5)
        server.close()

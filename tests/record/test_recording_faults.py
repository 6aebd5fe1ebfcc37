"""Recordings are private, hold no secret, fail cleanly and stay bounded: folder and file
modes, the robot's password kept out, a write that fails (file too large under
``RLIMIT_FSIZE``, in a subprocess), the recording folder's room, the images queue."""

from __future__ import annotations

import ctypes
import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from gazed.config import load_config, to_toml
from gazed.core.pages import Mode
from gazed.errors import OutputError
from gazed.record import schema
from gazed.record.writer import IMAGES_QUEUED, Recorder, check_room
from robot_adapters.naoqi_login import PASSWORD_VARIABLE, read_password
from tests.support.paths import file_mode
from tests.support.scripts import ignore_file_size_signal, run_result

ROOT = Path(__file__).resolve().parents[2]
SECRET = "hunter2-not-for-recordings"


def _recorder(root: Path, *, frames: bool = False, toml: str = "") -> Recorder:
    return Recorder.create(root, "s1", config_toml=toml, meta={"who": "p1"}, frames=frames)


def test_folders_are_0700_and_files_0600_whatever_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        root = tmp_path / "made" / "recordings"
        check_room(root, 0)
        assert not (tmp_path / "made").exists()  # checked, not made before a session
        recorder = _recorder(root, frames=True)
        recorder.write(schema.mark(1, 10))
        recorder.frame_image(7, np.zeros((8, 8, 3), dtype=np.uint8))
        recorder.finish()
    finally:
        os.umask(old)
    folder = root / "s1"
    for made in (tmp_path / "made", root, folder, folder / "frames"):
        assert file_mode(made) == 0o700, made
    files = [p for p in folder.rglob("*") if p.is_file()]
    assert {p.name for p in files} >= {"config.toml", "meta.json", "session.jsonl", "00000007.jpg"}
    for file in files:
        assert file_mode(file) == 0o600, file


def test_the_robot_password_is_nowhere_in_a_recording(tmp_path: Path) -> None:
    config = load_config(overrides=[f"robot.password={json.dumps(SECRET)}"])
    written = to_toml(config)
    assert SECRET not in written
    again = tomllib_loads(written)
    assert again["robot"]["password"] == ""
    recorder = _recorder(tmp_path, toml=written)
    recorder.write(
        schema.start(config, session="s1", participant="p1", condition=Mode.GAZE, timeouts_us=[1])
    )
    recorder.finish()
    for file in (tmp_path / "s1").rglob("*"):
        assert SECRET.encode() not in file.read_bytes(), file


def tomllib_loads(text: str) -> dict[str, dict[str, object]]:
    import tomllib

    return tomllib.loads(text)


def test_the_password_comes_from_the_environment_or_a_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    secret_file = tmp_path / "password"
    secret_file.write_text(f"{SECRET}\nsecond line ignored\n")
    secret_file.chmod(0o600)
    settings = load_config(overrides=[f"robot.password_file={json.dumps(str(secret_file))}"]).robot
    monkeypatch.delenv(PASSWORD_VARIABLE, raising=False)
    assert read_password(settings.password, settings.password_file) == SECRET
    monkeypatch.setenv(PASSWORD_VARIABLE, "from-the-environment")
    assert read_password(settings.password, settings.password_file) == "from-the-environment"
    monkeypatch.delenv(PASSWORD_VARIABLE)
    secret_file.unlink()
    with pytest.raises(ValueError, match=r"robot.password_file .* cannot read it"):
        read_password(settings.password, settings.password_file)


@pytest.mark.parametrize(
    ("mode", "lets"),
    [(0o644, "group and others read it"), (0o620, "group write it"), (0o604, "others read it")],
    ids=["0644", "0620", "0604"],
)
def test_a_password_file_others_may_read_is_refused_with_its_mode(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: int, lets: str
) -> None:
    secret_file = tmp_path / "password"
    secret_file.write_text(f"{SECRET}\n")
    secret_file.chmod(mode)
    settings = load_config(overrides=[f"robot.password_file={json.dumps(str(secret_file))}"]).robot
    monkeypatch.delenv(PASSWORD_VARIABLE, raising=False)
    with pytest.raises(ValueError, match=r"robot.password_file = .*password") as refused:
        read_password(settings.password, settings.password_file)
    assert str(refused.value).endswith(
        f": mode {mode:04o} lets {lets}; allowed: 0600 or 0400 (chmod 600 {secret_file})"
    )
    secret_file.chmod(0o400)
    assert read_password(settings.password, settings.password_file) == SECRET


def test_a_folder_without_the_room_asked_for_is_one_clear_line(tmp_path: Path) -> None:
    import shutil

    free_mb = shutil.disk_usage(tmp_path).free // 2**20
    with pytest.raises(OutputError, match=r"MB free, recording.min_free_mb asks for") as caught:
        check_room(tmp_path / "recordings", free_mb + 10**6)
    assert "\n" not in str(caught.value)
    check_room(tmp_path / "recordings", 0)


def test_gazed_check_refuses_a_folder_without_room(tmp_path: Path) -> None:
    from tests.support.cli import run_cli

    result = run_cli(
        "check",
        "--set",
        f"recording.dir={json.dumps(str(tmp_path / 'recordings'))}",
        "--set",
        f"recording.min_free_mb={2**40}",
    )
    assert result.code == 1
    assert "FAIL  recording folder: " in result.out
    assert "recording.min_free_mb asks for" in result.out
    assert "Traceback" not in result.err


def test_a_slow_disk_drops_images_and_counts_them_never_records(tmp_path: Path) -> None:
    recorder = _recorder(tmp_path, frames=True)
    image = np.zeros((8, 8, 3), dtype=np.uint8)
    for seq in range(IMAGES_QUEUED + 40):  # no flush meanwhile: the disk is slow
        recorder.frame_image(seq, image)
        recorder.write(schema.mark(1, seq))
    assert recorder.images_dropped == 40
    recorder.finish()
    lines = (tmp_path / "s1" / "session.jsonl").read_text().splitlines()
    assert len(lines) == IMAGES_QUEUED + 40
    assert len(list((tmp_path / "s1" / "frames").iterdir())) == IMAGES_QUEUED


def test_every_page_boundary_syncs_the_recording_to_the_disk(tmp_path: Path) -> None:
    recorder = _recorder(tmp_path)
    recorder.write(schema.mark(1, 1))
    recorder.checkpoint()  # written at once, without waiting for the next flush
    recorder._writer.submit(lambda: None).result()
    assert (tmp_path / "s1" / "session.jsonl").read_text().count("\n") == 1
    recorder.finish()


_FULL_RECORDER = """
import asyncio, json, resource, sys
from pathlib import Path
from gazed.record import schema
from gazed.record.writer import Recorder
root = Path(sys.argv[1])
recorder = Recorder.create(root, "s1", config_toml="", meta={})
resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))
async def main():
    flusher = asyncio.create_task(recorder.run())
    while not flusher.done():
        recorder.write(schema.mark(1, recorder.records))
        await asyncio.sleep(0.001)
    await recorder.close()  # a close after the failure raises nothing
asyncio.run(main())
print("RESULT", json.dumps({"error": recorder.error, "records": recorder.records}))
"""


def _limited(limit: int) -> None:
    ignore_file_size_signal()
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


def test_a_file_too_large_stops_the_recording_at_its_last_complete_record(
    tmp_path: Path,
) -> None:
    result = run_result(_FULL_RECORDER, str(tmp_path), timeout_s=60)
    assert "File too large" in result["error"]
    data = (tmp_path / "s1" / "session.jsonl").read_bytes()
    assert data.endswith(b"\n")
    lines = [json.loads(line) for line in data.splitlines()]
    assert [r["n"] for r in lines] == list(range(len(lines)))
    assert 0 < len(lines) < result["records"]


_FULL_DAEMON = """
import asyncio, json, resource, sys
from pathlib import Path
from gazed.service.bus.control import request
from gazed.service.daemon import Daemon
from gazed.service.session.manager import RECORDING_FAILED_SAY
from robot_adapters.mock_robot import MockRobot
from tests.support.live import FPS, live_config, participant, running, start_session
from tests.support.models import FACE_GREY, grey_frames
from tests.support.streams import until

tmp = Path(sys.argv[1])
robot = MockRobot(grey_frames(FACE_GREY), fps=FPS, seconds_per_word=0.05)
url = robot.start("tcp://127.0.0.1:0")
config = live_config(tmp, url, 40, "recording.min_free_mb=0")
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), int(sys.argv[2])))

def second_began():
    said = [c["args"][0] for c in robot.log.named("say")]
    told = said.index(RECORDING_FAILED_SAY) if RECORDING_FAILED_SAY in said else len(said)
    return said[told + 1 :] == ["This is 1."]

async def main():
    daemon = Daemon(config)
    out = {}
    async with running(daemon) as events:
        reader = asyncio.create_task(participant(robot, {}))
        first = await start_session(daemon.control.endpoint, participant="p1")
        await until(lambda: bool(daemon.finished_sessions), 60)
        await until(lambda: any(not h["recording_ok"] for h in events.of("health")), 10)
        # Published when the session ended; its subscriber may hear it a moment later.
        await until(lambda: any(e["event"] == "ended" for e in events.of("session", first)), 10)
        out["status"] = await request(daemon.control.endpoint, {"cmd": "status"})
        out["second"] = await start_session(daemon.control.endpoint, participant="p2")
        out["status_after"] = await request(daemon.control.endpoint, {"cmd": "status"})
        # The stop waits for the second session's first sentence: on a loaded machine it
        # could come before the session got that far.
        await until(second_began, 20)
        await request(daemon.control.endpoint, {"cmd": "stop"})
        reader.cancel()
        out["ended"] = [e["reason"] for e in events.of("session", first) if e["event"] == "ended"]
    out["first"] = first
    out["pages"] = len(daemon.finished_sessions[0].advances)
    out["said"] = [c["args"][0] for c in robot.log.named("say")]
    out["shown"] = [c["args"][0] for c in robot.log.named("showWebview")]
    out["told"] = RECORDING_FAILED_SAY
    print("RESULT", json.dumps(out), flush=True)

asyncio.run(main())
robot.close()
sys.stdout.flush()
import os; os._exit(0)
"""


@pytest.mark.needs_qi
def test_a_full_disk_mid_session_stops_it_cleanly_and_the_next_one_starts(
    tmp_path: Path,
) -> None:
    out = run_result(_FULL_DAEMON, str(tmp_path), "40000")
    assert out["ended"] == ["recording_failed"]
    assert 0 < out["pages"] < 40  # stopped mid-session
    assert out["status"]["recording_ok"] is False
    assert "File too large" in out["status"]["recording_error"]
    assert out["status_after"]["session"] == out["second"]
    assert out["status_after"]["recording_ok"] is True
    assert out["status_after"]["recording_error"] is None
    assert out["status_after"]["images_dropped"] == 0  # recording.frames is off
    # told once, before the second session's first sentence; then the tablet went blank
    told = out["said"].index(out["told"])
    assert out["said"][told + 1 :] == ["This is 1."]
    assert out["shown"].count("about:blank") == 1
    stream = tmp_path / "recordings" / out["first"] / "session.jsonl"
    data = stream.read_bytes()
    assert data.endswith(b"\n")
    lines = [json.loads(line) for line in data.splitlines()]
    assert [r["n"] for r in lines] == list(range(len(lines)))
    assert lines[0]["type"] == "start"


def test_gazed_run_once_exits_non_zero_when_the_recording_fails(tmp_path: Path) -> None:
    from tests.support.live import live_config

    config = live_config(tmp_path, "tcp://127.0.0.1:1", 40, "recording.min_free_mb=0")
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(4):
        cv2.imwrite(str(frames / f"{i}.png"), np.full((48, 64, 3), 60 * i, dtype=np.uint8))
    toml = tmp_path / "gazed.toml"
    toml.write_text(to_toml(config))
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "gazed",
            "run",
            "--once",
            "--config",
            str(toml),
            "--set",
            "robot.adapter=file",
            "--set",
            f"robot.video={json.dumps(str(frames))}",
            "--set",
            "robot.pace=fixed",
            "--set",
            "robot.rate_hz=20",
            "--set",
            "robot.loop=true",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        preexec_fn=lambda: _limited(30000),
        check=False,
    )
    assert done.returncode != 0
    assert "recording_failed" in done.stderr
    assert "Traceback" not in done.stderr


def _without_root_override() -> None:
    """Run as root but bound by file modes, as the service's own user is: drop the
    capabilities that let root write anywhere (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH) from
    the bounding set, which the exec that follows makes effective."""
    if os.geteuid() != 0:
        return
    libc = ctypes.CDLL(None, use_errno=True)
    pr_capbset_drop, cap_dac_override, cap_dac_read_search = 24, 1, 2
    for capability in (cap_dac_override, cap_dac_read_search):
        if libc.prctl(pr_capbset_drop, capability, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def test_a_read_only_recording_folder_is_one_line_at_start_and_no_session_runs(
    tmp_path: Path,
) -> None:
    from tests.support.live import live_config

    read_only = tmp_path / "recordings"
    read_only.mkdir(mode=0o500)
    config = live_config(tmp_path, "tcp://127.0.0.1:1", 3, "recording.min_free_mb=0")
    toml = tmp_path / "gazed.toml"
    toml.write_text(to_toml(config))
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "0.png"), np.full((48, 64, 3), 60, dtype=np.uint8))
    file_robot = [
        "robot.adapter=file",
        f"robot.video={json.dumps(str(frames))}",
        "robot.pace=fixed",
        "robot.rate_hz=20",
        "robot.loop=true",
    ]
    done = subprocess.run(
        [sys.executable, "-m", "gazed", "run", "--once", "--config", str(toml)]
        + [arg for setting in file_robot for arg in ("--set", setting)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        preexec_fn=_without_root_override,
        check=False,
    )
    # said when it starts, and again when --once's session is refused
    assert done.returncode != 0
    said = [line for line in done.stderr.splitlines() if "cannot write the recording" in line]
    assert said, done.stderr[-3000:]
    assert all(str(read_only) in line and "Permission denied" in line for line in said)
    assert "Traceback" not in done.stderr
    assert "internal error" not in done.stderr
    assert list(read_only.iterdir()) == []


def test_an_image_that_cannot_be_written_costs_no_record(tmp_path: Path) -> None:
    # The frames' folder gone (a full or failing second disk behaves alike): the records
    # buffered with the images are still written, every one, and the images are counted.
    recorder = _recorder(tmp_path, frames=True)
    (tmp_path / "s1" / "frames").rmdir()
    (tmp_path / "s1" / "frames").write_bytes(b"")  # not a folder: every image write fails
    image = np.zeros((8, 8, 3), dtype=np.uint8)
    for seq in range(6):
        recorder.frame_image(seq, image)
        recorder.write(schema.mark(1, seq))
    recorder.checkpoint()
    recorder.finish()
    assert recorder.ok
    assert recorder.images_dropped == 6
    lines = (tmp_path / "s1" / "session.jsonl").read_text().splitlines()
    assert [json.loads(line)["n"] for line in lines] == list(range(6))


_NO_DESCRIPTORS = """
import json, os, resource, sys
from pathlib import Path
from gazed.record import schema
from gazed.record.writer import Recorder
recorder = Recorder.create(Path(sys.argv[1]), "s1", config_toml="", meta={})
soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
resource.setrlimit(resource.RLIMIT_NOFILE, (256, hard))
held = []
try:
    while True:  # every descriptor taken, as a flood of connections would take them
        held.append(os.open(os.devnull, os.O_RDONLY))
except OSError as why:
    full = why.strerror
recorder.write(schema.mark(1, 0))
recorder.checkpoint()  # its folder sync finds no descriptor free
recorder._writer.submit(lambda: None).result()
during = recorder.error
for fd in held:
    os.close(fd)
recorder.write(schema.mark(1, 1))
recorder.finish()
print("RESULT", json.dumps({"full": full, "during": during, "after": recorder.error}))
"""


def test_running_out_of_descriptors_passes_and_never_fails_the_recording(
    tmp_path: Path,
) -> None:
    result = run_result(_NO_DESCRIPTORS, str(tmp_path), timeout_s=60)
    assert result["full"] == "Too many open files"
    assert result["during"] is None
    assert result["after"] is None
    lines = (tmp_path / "s1" / "session.jsonl").read_text().splitlines()
    assert [json.loads(line)["n"] for line in lines] == [0, 1]

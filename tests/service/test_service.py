"""``gazed run`` as a process (SIGTERM, kill -9), ``gazed demo``, ``check``, ``events``,
``control``: the service as its users start it."""

from __future__ import annotations

import asyncio
import json
import os
import pty
import re
import signal
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from gazed.config import to_toml
from gazed.service.daemon import SHUTDOWN_S, Daemon
from tests.support.cli import run_cli
from tests.support.group import signalled_group
from tests.support.live import (
    FPS,
    flushed_frames,
    live_config,
    of_type,
    participant,
    write_scenario,
)
from tests.support.paths import REPO
from tests.support.streams import free_port, until

pytestmark = pytest.mark.needs_qi


def _start(tmp_path: Path, robot_url: str, *extra: str) -> tuple[subprocess.Popen[bytes], Path]:
    config = live_config(tmp_path, robot_url, 3, "scenario.timeout_s=30", *extra)
    path = tmp_path / "gazed.toml"
    path.write_text(to_toml(config))
    process = subprocess.Popen(
        [sys.executable, "-m", "gazed.cli", "run", "--config", str(path), "--once"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    return process, tmp_path / "recordings"


def _session_folder(recordings: Path) -> Path:
    (folder,) = recordings.iterdir()
    return folder


def _lines(folder: Path) -> list[str]:
    return (folder / "session.jsonl").read_text().splitlines()


async def test_sigterm_mid_page_stops_cleanly_and_loses_nothing(tmp_path: Path, robot: Any) -> None:
    process, recordings = _start(tmp_path, robot.url)
    try:
        await until(lambda: bool(robot.log.named("showWebview")), 60)
        # Page 1 on screen and frames on disk (flushed twice a second), however busy the
        # machine: the stop then comes mid-page, with records to keep.
        await until(lambda: flushed_frames(recordings) >= FPS / 2, 30)
        process.send_signal(signal.SIGTERM)
        # The daemon bounds its own stop by SHUTDOWN_S, step by step (resources.py); the
        # wait here only keeps a hung stop from hanging the suite.
        code = await asyncio.to_thread(process.wait, SHUTDOWN_S + 30)
    finally:
        process.kill()
        _, err = process.communicate()
    assert code == 1, err.decode()[-2000:]  # --once: the scenario did not finish
    assert robot.log.named("unsubscribe")  # the camera was released
    lines = _lines(_session_folder(recordings))
    records = [json.loads(line) for line in lines]  # every line whole
    assert records[-1]["type"] == "end"
    assert records[-1]["reason"] == "shutdown"
    frames = of_type(records, "frame")
    assert len(frames) >= FPS / 2
    # Nothing lost between flushes: the records are numbered, without a gap.
    assert [r["n"] for r in records] == list(range(len(records)))


async def test_kill_9_keeps_every_flushed_record_whole(tmp_path: Path, robot: Any) -> None:
    # The recording is flushed every FLUSH_S (0.5 s): what kill -9 loses is what came
    # after the last flush. Seen here without a clock: the flushes keep coming while the
    # session runs, and every record flushed before the kill is on disk, in order.
    process, recordings = _start(tmp_path, robot.url)
    try:
        await until(lambda: bool(robot.log.named("showWebview")), 60)
        await until(lambda: flushed_frames(recordings) >= FPS, 60)
        before = flushed_frames(recordings)
        await until(lambda: flushed_frames(recordings) > before, 30)
        seen = flushed_frames(recordings)
        process.kill()
        await asyncio.to_thread(process.wait, 10)
    finally:
        process.kill()
        process.communicate()
    lines = _lines(_session_folder(recordings))
    records = []
    for line in lines:
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:  # a torn last line is possible, nothing before it
            assert line is lines[-1]
    assert [r["n"] for r in records] == list(range(len(records)))
    assert len(of_type(records, "frame")) >= seen > before


def demo_command(tmp_path: Path, *extra: str, reading_s: float = 1.0, pages: int = 2) -> list[str]:
    scenario = write_scenario(tmp_path / "scenario", pages)
    return [
        sys.executable,
        "-m",
        "gazed.cli",
        "demo",
        "--reading-s",
        str(reading_s),
        "--seconds-per-word",
        "0",
        "--set",
        f"scenario.path={json.dumps(str(scenario))}",
        "--set",
        'events.pub="tcp://127.0.0.1:0"',
        "--set",
        'events.control="tcp://127.0.0.1:0"',
        "--set",
        'pages.listen="127.0.0.1:0"',
        "--set",
        'console.listen="127.0.0.1:0"',
        "--set",
        f"recording.dir={json.dumps(str(tmp_path / 'rec'))}",
        *extra,
    ]


def test_demo_runs_the_whole_loop_without_robot_or_weights(tmp_path: Path) -> None:
    done = subprocess.run(
        demo_command(tmp_path),
        check=False,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,  # no terminal: it ends with its session, as in CI
    )
    assert done.returncode == 0, done.stderr[-2000:]
    out = done.stdout
    # Where to look comes first, each with what to run; nothing of qi's or the logs' own.
    head = out.splitlines()[1:6]
    assert head[0] == "where to look:"
    assert head[1].startswith("  the tablet, in a browser: http://127.0.0.1:")
    assert head[1].endswith("/tablet")
    assert head[2].startswith("  the console, in a browser: http://127.0.0.1:")
    assert head[2].endswith("/console")
    # As the shell that ran it types gazed: `gazed`, or its script's path (test_hints.py).
    assert head[3].startswith("  the live events:  ")
    assert "gazed events --endpoint tcp://127.0.0.1:" in head[3]
    assert head[4].startswith("  the daemon:       ")
    assert "gazed control status --endpoint tcp://" in head[4]
    assert "[W]" not in done.stderr
    assert "qi.path.sdklayout" not in out  # libqi writes to stdout
    assert "frame rejected" not in out + done.stderr
    assert out.splitlines()[-1].startswith("frames: ")
    for line in (
        "calibration check: the robot asks for a look at its eyes, then at its tablet",
        "  face ",
        "(corrected rates are measured on the frames the correction was learnt from)",
        "page 1 shown",
        "page 1: idle -> engaged",
        "page 1 advanced by gaze",
        "page 2 advanced",
        "1 of 1 turns by gaze (of 2 pages; page 2, the last, ends the session)",
    ):
        assert line in out, out
    # The check first, with the scripted participant looking where the robot asks.
    face = next(line for line in out.splitlines() if line.startswith("  face "))
    tablet = next(line for line in out.splitlines() if line.startswith("  tablet "))
    for target in (face, tablet):
        assert " 0 with gaze" not in target
    assert out.index("adaptive detector's correction") < out.index("page 1 shown")
    assert out.index("page 1 shown") < out.index("page 1 advanced") < out.index("page 2 shown")
    (check,) = (tmp_path / "rec" / "calibrations").iterdir()
    assert (check / "session.jsonl").read_text().count('"type": "calibration"') == 1
    assert "Traceback" not in done.stderr


def test_the_demo_button_condition_has_a_participant_who_presses(tmp_path: Path) -> None:
    done = subprocess.run(
        # Two seconds of reading: the shadow detector's window fills well before the press,
        # also with frames lost to a loaded machine.
        demo_command(tmp_path, "--condition", "button", "--once", reading_s=2.0, pages=3),
        check=False,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    out = done.stdout
    assert "the participant reads each page, then looks at the robot, and presses" in out
    assert "page 1 advanced by button" in out
    assert "page 1: idle -> engaged (shadow detector)" in out
    # They look at the robot before they press: the shadow detector sees the look.
    assert "page 1: engaged -> disengaged (shadow detector)" in out
    assert "2 of 2 turns by the participant's button (of 3 pages" in out
    (recording,) = (p for p in (tmp_path / "rec").iterdir() if p.name != "calibrations")
    replayed = run_cli("replay", recording)
    assert replayed.code == 0, replayed.err
    assert "no completion" not in replayed.out
    for page in (1, 2, 3):  # each completion before its press, as a look before a press is
        assert re.search(rf"^  page {page}: -\d+\.\d+ s from the press$", replayed.out, re.M)
    assert "turns: 2, completed by the shadow detector: 2 (100.0 %)" in replayed.out
    reported = run_cli("report", recording, "--out", tmp_path / "report")
    assert reported.code == 0, reported.err
    assert "button: 1 participant, the shadow detector's success rate mean 100.0 %" in reported.out


def test_the_demo_on_a_terminal_stays_up_after_its_session_until_ctrl_c(tmp_path: Path) -> None:
    # A terminal on stdin, as a newcomer runs it: the daemon serves on for the console.
    controller, terminal = pty.openpty()
    demo = subprocess.Popen(
        demo_command(tmp_path),
        cwd=REPO,
        stdin=terminal,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    os.close(terminal)
    try:
        assert demo.stdout is not None
        seen: list[str] = []
        for line in demo.stdout:
            seen.append(line)
            if line.startswith("the session is over"):
                break
        out = "".join(seen)
        assert seen[-1] == (
            "the session is over; the daemon stays up so you can try the console: Start, "
            "Mark, the calibration check. Ctrl-C to stop\n"
        ), out
        assert "1 of 1 turns by gaze (of 2 pages" in seen[-2], out
        control = next(line for line in seen if "gazed control status --endpoint" in line)
        endpoint = control.rsplit(" ", 1)[-1].strip()
        # Still up: a start is answered, as the console's Start button would be.
        started = run_cli("control", "start", "--participant", "p02", "--endpoint", endpoint)
        assert started.code == 0, started.err
        assert json.loads(started.out)["ok"] is True
        assert demo.poll() is None
        demo.send_signal(signal.SIGINT)
        rest, err = demo.communicate(timeout=60)
    finally:
        os.close(controller)
        if demo.poll() is None:
            demo.kill()
            demo.communicate()
    assert demo.returncode == 0, err[-2000:]
    assert "session ended (shutdown)" in rest, rest
    assert rest.splitlines()[-1].startswith("frames: "), rest
    assert "Traceback" not in err


def test_the_demo_makes_a_console_beyond_loopback_a_token_of_its_own(tmp_path: Path) -> None:
    # As in the Docker image, whose console `docker run -p` reaches on every address.
    command = demo_command(tmp_path, "--set", 'console.listen="0.0.0.0:0"', reading_s=2.0)
    demo = subprocess.Popen(
        command,
        cwd=REPO,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert demo.stdout is not None
        said = next(
            (line for line in demo.stdout if line.startswith("  the console, in a browser: ")),
            "",
        )
        url = said.split(": ", 1)[-1].strip()
        keyless, _, token = url.partition("?token=")
        assert keyless.startswith("http://127.0.0.1:"), said
        assert keyless.endswith("/console"), said
        assert len(token) >= 32
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(keyless, timeout=5)
        # The error holds the answer, and through it the socket: closed here, not by the
        # garbage collector in whichever test runs next (a ResourceWarning there).
        refused.value.close()
        assert refused.value.code == 403
        # A browser's way: the token once, then its cookie.
        browser = urllib.request.build_opener(urllib.request.HTTPCookieProcessor())
        with browser.open(url, timeout=5) as page:
            assert (page.status, page.url) == (200, keyless)
        out, err = demo.communicate(timeout=120)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.communicate()
    assert demo.returncode == 0, err[-2000:]
    assert "session ended (finished)" in out


async def test_events_and_control_commands(tmp_path: Path, robot: Any) -> None:
    daemon = Daemon(live_config(tmp_path, robot.url, 1))
    task = asyncio.create_task(daemon.run())
    printer = None
    try:
        await until(daemon.ready.is_set, 20)
        reader = asyncio.create_task(participant(robot, {}))
        command = [sys.executable, "-m", "gazed.cli", "events", "--topic", "page", "--json"]
        command += ["--count", "2", "--endpoint", daemon.publisher.endpoint]
        printer = subprocess.Popen(
            command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        await until(lambda: bool(daemon.health().frames_in), 20)
        # The printer's start (an interpreter and its imports) takes seconds on a loaded
        # machine: wait until its connection is counted, then for its subscription to pass.
        await until(lambda: daemon.health().subscribers >= 1, 30)
        await asyncio.sleep(0.5)
        control = daemon.control.endpoint
        status = await asyncio.to_thread(run_cli, "control", "status", "--endpoint", control)
        assert status.code == 0
        assert json.loads(status.out)["session"] is None
        started = await asyncio.to_thread(
            run_cli, "control", "start", "--participant", "p9", "--endpoint", control
        )
        assert started.code == 0
        out, err = await asyncio.to_thread(printer.communicate, timeout=30)
        assert printer.returncode == 0, err
        reader.cancel()
    finally:
        if printer is not None and printer.poll() is None:
            printer.kill()
            printer.communicate()  # reaped and its pipes closed, not left to a later test
        daemon.request_stop()
        await asyncio.wait_for(task, 10)
    events = [json.loads(line) for line in out.splitlines()]
    assert [(e["topic"], e["page"], e["event"]) for e in events] == [
        ("page", 1, "shown"),
        ("page", 1, "advanced"),
    ]
    assert events[0]["session"] == json.loads(started.out)["session"]


def test_control_without_a_daemon_says_so() -> None:
    result = run_cli("control", "status", "--endpoint", f"tcp://127.0.0.1:{free_port()}")
    assert result.code == 1
    assert "nothing accepted the connection" in result.err
    assert "is gazed run running" in result.err


def test_run_with_a_busy_port_is_one_line(tmp_path: Path) -> None:
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        config = live_config(tmp_path, "tcp://127.0.0.1:1", 1, f'pages.listen="127.0.0.1:{port}"')
        path = tmp_path / "gazed.toml"
        path.write_text(to_toml(config))
        done = subprocess.run(
            [sys.executable, "-m", "gazed.cli", "run", "--config", str(path)],
            check=False,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith("gazed run: pages.listen")


def test_run_on_a_missing_video_is_one_line(tmp_path: Path) -> None:
    config = live_config(tmp_path, "tcp://127.0.0.1:1", 1)
    path = tmp_path / "gazed.toml"
    path.write_text(to_toml(config))
    missing = json.dumps(str(tmp_path / "missing.mp4"))
    result = run_cli(
        "run", "--config", path, "--set", "robot.adapter=file", "--set", f"robot.video={missing}"
    )
    assert result.code == 2
    assert result.err.strip().splitlines()[-1].startswith("gazed run: robot.video")


@pytest.mark.parametrize("sent", [signal.SIGINT, signal.SIGTERM])
async def test_subscribers_hear_the_shutdown_when_the_whole_group_is_signalled(
    tmp_path: Path, robot: Any, sent: signal.Signals
) -> None:
    # Ctrl-C in a terminal, and systemd's KillMode=control-group with the shipped unit,
    # signal every process of the group: the events relay died first, and subscribers
    # never heard the session end.
    events, control = free_port(), free_port()
    config = live_config(
        tmp_path,
        robot.url,
        3,
        "scenario.timeout_s=30",
        f'events.pub="tcp://127.0.0.1:{events}"',
        f'events.control="tcp://127.0.0.1:{control}"',
    )
    result = await signalled_group(config, events, control, sent)
    assert result["error"] is None, result
    assert result["heard"] == [("started", None), ("ended", "shutdown")]
    assert result["recorded_end"] == ["shutdown"]
    assert result["exit_code"] == 0, result.get("stderr_tail")

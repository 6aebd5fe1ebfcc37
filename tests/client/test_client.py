"""``gazed.client`` against a real daemon on loopback and the mock robot: the blocking and
the asyncio client's commands, typed events and waits, a refusal, no daemon at all, a
daemon that restarts under a subscriber, and CURVE keys by path."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from gazed.client import (
    AsyncClient,
    CalibrationFinished,
    Client,
    CommandRefused,
    DaemonUnavailable,
    Event,
    Keys,
    Mark,
    PageShown,
    SessionEnded,
    SessionStarted,
    WaitTimeout,
)
from gazed.config import to_toml
from gazed.record.reader import read_recording
from gazed.record.schema import Kind
from gazed.service.daemon import Daemon
from tests.support.cli import run_cli
from tests.support.live import live_config, participant, running
from tests.support.paths import REPO
from tests.support.streams import free_port, until

pytestmark = pytest.mark.needs_qi

CHECK = ("calibration.settle_s=0.2", "calibration.collect_s=0.5")


@contextlib.asynccontextmanager
async def serving(daemon: Daemon) -> AsyncIterator[None]:
    """The daemon serving (a CURVE one: no subscriber of the rig's gets its events)."""
    task = asyncio.create_task(daemon.run())
    try:
        await until(lambda: daemon.ready.is_set() or task.done(), 20)
        if task.done():
            task.result()
        yield
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10)


def fixed_ports(tmp_path: Path, robot_url: str, *extra: str) -> Any:
    """A live configuration whose sockets keep their ports across a restart."""
    return live_config(
        tmp_path,
        robot_url,
        2,
        *CHECK,
        f'events.pub="tcp://127.0.0.1:{free_port()}"',
        f'events.control="tcp://127.0.0.1:{free_port()}"',
        *extra,
    )


async def test_the_blocking_client_runs_a_session(tmp_path: Path, robot: Any) -> None:
    config = fixed_ports(tmp_path, robot.url, "scenario.timeout_s=30")
    daemon = Daemon(config)
    async with running(daemon):
        reader = asyncio.create_task(participant(robot, {}))

        def experiment() -> tuple[Any, ...]:
            with Client(config.events.pub, config.events.control) as gazed:
                check = gazed.calibrate("p01")
                session = gazed.start("p01", "gaze")
                started = gazed.wait_for("session", timeout=20)
                shown = gazed.wait_for("page", lambda e: isinstance(e.payload, PageShown), 20)
                page = gazed.mark("question 3")
                marked = gazed.wait_for("mark", timeout=20)
                status, health = gazed.status()
                with pytest.raises(CommandRefused, match="is running; stop it first"):
                    gazed.start("p02")
                seen: list[Event[Any]] = []
                for event in gazed.events({"page", "session"}):
                    seen.append(event)
                    if isinstance(event.payload, SessionEnded):
                        break
                return check, session, started, shown, page, marked, status, health, seen

        try:
            (
                check,
                session,
                started,
                shown,
                page,
                marked,
                status,
                health,
                seen,
            ) = await asyncio.to_thread(experiment)
        finally:
            reader.cancel()
    assert isinstance(check, CalibrationFinished)
    assert check.participant == "p01"
    assert isinstance(started.payload, SessionStarted)
    assert (started.session, started.payload.participant) == (session, "p01")
    assert shown.payload.page == page == 1
    assert isinstance(marked.payload, Mark)
    assert marked.payload.label == "question 3"
    assert (status.session, status.participant, status.condition) == (session, "p01", "gaze")
    assert health.robot_connected
    assert all(e.topic in ("page", "session") for e in seen)
    assert seen[-1].payload.reason == "finished"
    (mark,) = read_recording(tmp_path / "recordings" / session).of(Kind.MARK)
    assert mark["label"] == "question 3"


async def test_the_async_client_does_the_same(tmp_path: Path, robot: Any) -> None:
    config = fixed_ports(tmp_path, robot.url)
    daemon = Daemon(config)
    async with running(daemon):
        reader = asyncio.create_task(participant(robot, {1: "timeout"}))
        try:
            async with AsyncClient(config.events.pub, config.events.control) as gazed:
                check = await gazed.calibrate("p02")
                session = await gazed.start("p02")
                await gazed.wait_for("page", lambda e: isinstance(e.payload, PageShown), 20)
                assert await gazed.mark() == 1
                marked = await gazed.wait_for("mark", timeout=20)
                status, _ = await gazed.status()
                topics = []
                async for event in gazed.events(["session", "gaze"]):
                    topics.append(event.topic)
                    if isinstance(event.payload, SessionEnded):
                        break
                with pytest.raises(CommandRefused, match="no session is running"):
                    await gazed.stop()
                with pytest.raises(WaitTimeout, match=r"no 'calibration' event within 0\.5 s"):
                    await gazed.wait_for("calibration", timeout=0.5)
        finally:
            reader.cancel()
    assert isinstance(check, CalibrationFinished)
    assert marked.payload.label is None
    assert "label" not in marked.payload.fields()  # the wire as it was before labels
    assert status.session == session
    assert "gaze" in topics
    assert set(topics) == {"session", "gaze"}


def test_no_daemon_is_one_error_naming_the_endpoint_within_the_timeout() -> None:
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    with Client(control=endpoint, timeout=0.5) as gazed:
        began = time.monotonic()
        with pytest.raises(DaemonUnavailable) as caught:
            gazed.status()
        assert time.monotonic() - began < 10  # bounded: nothing waits for ever
    said = str(caught.value)
    assert endpoint in said
    assert "is gazed run running" in said
    assert "events.control" in said
    assert "CURVE" not in said


async def test_a_subscriber_keeps_going_across_a_daemon_restart(
    tmp_path: Path, robot: Any, caplog: pytest.LogCaptureFixture
) -> None:
    config = fixed_ports(tmp_path, robot.url, "events.health_s=0.1")
    caplog.set_level(logging.WARNING, logger="gazed.client")
    async with AsyncClient(config.events.pub, config.events.control) as gazed:
        async with running(Daemon(config)):
            first = await gazed.wait_for("health", timeout=20)
        async with running(Daemon(config)):
            again = await gazed.wait_for("health", timeout=20)
            later = await gazed.wait_for("health", timeout=20)
    assert first.topic == again.topic == "health"
    assert later.seq > again.seq  # in order, nothing twice
    said = [r.getMessage() for r in caplog.records]
    assert len([s for s in said if "lost the daemon" in s]) == 1
    assert len([s for s in said if "is back" in s]) == 1
    assert config.events.pub in said[0]


async def test_curve_keys_by_path_and_from_config(tmp_path: Path, robot: Any) -> None:
    keys = tmp_path / "keys"
    assert run_cli("keys", "new", keys).code == 0
    config = fixed_ports(
        tmp_path,
        robot.url,
        f'events.curve_server_secret="{keys / "server.key_secret"}"',
        f'events.curve_allowed_clients="{keys / "clients"}"',
    )
    path = tmp_path / "gazed.toml"
    path.write_text(to_toml(config))
    async with serving(Daemon(config)):
        by_path = Keys(keys / "client.key_secret", keys / "server.key")
        async with AsyncClient(config.events.pub, config.events.control, by_path) as gazed:
            status, _ = await gazed.status()
            assert status.session is None
            assert (await gazed.wait_for("health", timeout=20)).topic == "health"
        configured = AsyncClient.from_config(path)  # the keys beside the server's secret
        try:
            assert configured.endpoints.control == config.events.control
            assert (await configured.status())[0].session is None
        finally:
            configured.close()
        async with AsyncClient(config.events.pub, config.events.control, timeout=0.5) as bare:
            with pytest.raises(DaemonUnavailable) as caught:
                await bare.status()
            assert "CURVE" not in str(caught.value)
        other = tmp_path / "other"
        assert run_cli("keys", "new", other).code == 0
        wrong = Keys(other / "client.key_secret", keys / "server.key")
        async with AsyncClient(config.events.pub, config.events.control, wrong, timeout=0.5) as c:
            with pytest.raises(DaemonUnavailable, match=r"curve_allowed_clients"):
                await c.status()


def test_importing_the_client_leaves_the_daemons_modules_out() -> None:
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import gazed.client"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    )
    imported = {line.rsplit("|", 1)[-1].strip() for line in done.stderr.splitlines()}
    assert "gazed.client" in imported
    assert not {"aiohttp", "onnxruntime", "gazed.service.daemon"} & imported

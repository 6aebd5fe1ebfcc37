"""What each adapter says of itself from its settings, without connecting, and that this
description alone is what ``gazed check`` and the page server learn of a robot."""

from __future__ import annotations

import dataclasses
import io
import socket
import sys
from pathlib import Path
from types import ModuleType

import pytest

from gazed.cli.check import Report, run_checks
from gazed.config import Config, load_config
from gazed.registry import resolve
from gazed.service.robot import described
from gazed.service.web.tablet_clients import LOOPBACK, allowed_clients
from robot_adapters import ADAPTERS
from robot_adapters.base import AdapterError, AdapterKind, Description, Probe, RobotAdapter
from robot_adapters.file import FileAdapter
from robot_adapters.pepper import PepperAdapter
from robot_adapters.settings import RobotSettings
from robot_adapters.webcam import WebcamAdapter
from tests.support.streams import free_port

# Typed as the registry's entries: mypy checks that each class is an AdapterKind.
KINDS: dict[str, AdapterKind] = {
    "file": FileAdapter,
    "webcam": WebcamAdapter,
    "pepper": PepperAdapter,
}


def test_every_registered_adapter_describes_itself_without_opening_anything() -> None:
    assert sorted(KINDS) == sorted(ADAPTERS)
    # A camera that is not there: building the webcam would fail, describing it does not.
    settings = RobotSettings(camera="/no/such/camera", video="/no/such/video.mp4")
    for name, kind in KINDS.items():
        assert resolve(ADAPTERS, name, "robot.adapter") is kind
        description = kind.describe(settings)
        assert description.where
        assert description.fix
    with pytest.raises(AdapterError):
        WebcamAdapter.from_settings(settings)


def test_the_file_and_the_webcam_have_no_tablet_and_no_probe() -> None:
    settings = RobotSettings(camera="2", video="clip.mp4")
    assert FileAdapter.describe(settings) == Description(
        "clip.mp4", "check robot.video: a video file or a folder of images"
    )
    webcam = WebcamAdapter.describe(settings)
    assert (webcam.where, webcam.tablet, webcam.tablet_host, webcam.probe) == (
        "camera 2",
        False,
        "",
        None,
    )


def test_pepper_has_a_tablet_on_the_robots_host() -> None:
    described_at = PepperAdapter.describe(RobotSettings(url="tcps://pepper.local:9503"))
    assert described_at.where == "tcps://pepper.local:9503"
    assert (described_at.tablet, described_at.tablet_host) == (True, "pepper.local")
    assert described_at.probe is not None
    assert described_at.probe.answered == (
        "something answers at tcps://pepper.local:9503, but not as NAOqi"
    )
    # An address urlsplit refuses has no host to serve: loopback, and its connection fails.
    assert PepperAdapter.describe(RobotSettings(url="tcp://[::1")).tablet_host == ""


async def test_peppers_probe_tells_nothing_from_something() -> None:
    port = free_port()
    nothing = PepperAdapter.describe(RobotSettings(url=f"tcp://127.0.0.1:{port}")).probe
    assert nothing is not None
    found = await nothing.reach()
    assert found is not None
    assert found.startswith(f"nothing answers at 127.0.0.1:{port} (")
    with socket.create_server(("127.0.0.1", 0)) as server:
        url = f"tcp://127.0.0.1:{server.getsockname()[1]}"
        something = PepperAdapter.describe(RobotSettings(url=url)).probe
        assert something is not None
        assert await something.reach() is None


class _StandIn:
    """A robot of a new kind, registered under a name of its own: only its description."""

    @classmethod
    def describe(cls, settings: RobotSettings) -> Description:
        async def reach() -> str | None:
            return "no stand-in at the far end"

        probe = Probe(reach, "switch the stand-in on", "the stand-in is not itself")
        return Description("the far end", "fix the stand-in", True, "10.1.2.3", probe)

    @classmethod
    def from_settings(cls, settings: RobotSettings) -> RobotAdapter:
        raise AssertionError("never built: its probe found nothing")


@pytest.fixture
def stand_in(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Config:
    """A configuration whose robot.adapter names a kind only the registry knows."""
    module = ModuleType("stand_in_adapter")
    module.StandIn = _StandIn  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "stand_in_adapter", module)
    monkeypatch.setitem(ADAPTERS, "stand-in", "stand_in_adapter:StandIn")
    config = load_config(overrides=[f"recording.dir={str(tmp_path)!r}"])
    return dataclasses.replace(config, robot=dataclasses.replace(config.robot, adapter="stand-in"))


def test_a_new_kind_is_known_by_its_description_alone(stand_in: Config) -> None:
    assert described(stand_in).where == "the far end"
    assert allowed_clients(stand_in) == ("10.1.2.3",)
    assert allowed_clients(load_config()) == LOOPBACK
    out = io.StringIO()
    run_checks(stand_in, Report(out))
    lines = out.getvalue().splitlines()
    failed = lines.index("FAIL  robot: no stand-in at the far end")
    assert lines[failed + 1] == "      next: switch the stand-in on"
    assert lines[failed + 2] == "skip  camera frame: the robot does not answer"

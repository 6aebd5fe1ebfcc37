"""The page server (gazed/service/web/tablet.py) on loopback for the tests of the tablet's
pages: a tablet whose screen the test sets, the server on a scenario of its own, the URLs
under the session's key, and a request to it in one call."""

from __future__ import annotations

import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from gazed.service.scenario_folder import load_scenario
from gazed.service.web.tablet import PageServer, TabletState
from tests.support.live import write_scenario


def fetch(
    url: str, data: bytes | None = None, headers: dict[str, str] | None = None
) -> tuple[int, str]:
    """The status and body of a GET (a POST with ``data``), refusals included."""
    request = urllib.request.Request(url, data=data, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=10) as reply:
            return reply.status, reply.read().decode()
    except urllib.error.HTTPError as error:
        return error.code, error.read().decode()


class Tablet:
    """What is on screen, changed by the test; the presses handed on (each shows the next
    page, as the session would)."""

    def __init__(self, state: TabletState) -> None:
        self.state = state
        self.pressed: list[int] = []

    def press(self, page: int) -> bool:
        self.pressed.append(page)
        self.state = TabletState(self.state.session, page + 1, self.state.button)
        return True


async def serve_pages(tmp_path: Path, tablet: Tablet, **options: Any) -> PageServer:
    """A started page server on a free loopback port, for a scenario of three pages, showing
    what ``tablet`` says; ``options`` go to :class:`PageServer`."""
    scenario = load_scenario(write_scenario(tmp_path / "scenario", 3))
    server = PageServer(scenario, state=lambda: tablet.state, press=tablet.press, **options)
    await server.start("127.0.0.1:0")
    return server


def keyed_url(server: PageServer) -> str:
    """The base URL with the session's key, as the pages' URLs carry it."""
    return server.target_url().removesuffix("/calibration/target")

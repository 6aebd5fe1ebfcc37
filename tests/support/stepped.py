"""A stepped rig for the daemon: time moves only with the frames it delivers.

The live rig (tests/support/live.py) runs on the wall clock: a participant looks at the
tablet for 0.6 s of real time, and on a loaded machine fewer of those frames are processed,
so what a page's windows hold depends on how busy the machine is. Here a
:class:`SteppedClock` is the daemon's host clock, and a :class:`SteppedRobot` hands the
daemon frame k, captured at k / fps, only once frame k - 1 has gone through inference,
moving the clock to that frame's arrival first. The participant is a function of the frames
since a page was shown; the watchdog, the windows and the grace follow the frames. A loaded
machine runs the same session more slowly, never differently.

The robot is the one fake (a robot cannot run here); the daemon, its sockets, the model and
the recording are the real ones.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from typing import TYPE_CHECKING, Any

from gazed.core.timebase import to_us
from robot_adapters.base import Frame, Health, Image
from tests.support.live import FPS, LOOK_AT_TABLET_S, running
from tests.support.models import ELSEWHERE_GREY, FACE_GREY, TABLET_GREY, grey_frames

if TYPE_CHECKING:
    from gazed.config import Config
    from gazed.service.daemon import Daemon
    from gazed.service.pipeline import FrameResult
    from gazed.vision.estimator import Estimator
    from tests.support.live import Subscriber

TRANSPORT_US = 30_000
"""From capture to arrival at the host, the same for every frame (a robot on WiFi)."""
LOOK_FRAMES = round(LOOK_AT_TABLET_S * FPS)
"""How many frames a participant reads a page for (at the tablet)."""
SAY_FRAMES = 6
"""How many frames a sentence takes (0.3 s)."""
CHECK_TARGET = "/calibration/target"
"""The end of the calibration check's dot's URL."""


SETTLE_ROUNDS = 1000
"""The most turns of the event loop :func:`settled` takes (a daemon that never settles)."""


async def settled() -> None:
    """Once the daemon has done all it can do before the next frame: no task of the loop
    is ready to run. What a frame set off (a page's timeout, the advance, the next page
    shown, its events and records) then happens before the clock moves again, however busy
    the machine is; frame k+1 would otherwise move the clock under a page being shown.

    asyncio has no public "every task is blocked" (trio has
    ``trio.testing.wait_all_tasks_blocked``): the loop's queue of ready callbacks is read.
    A task waiting on a thread or a socket is blocked here, which is what is wanted: the
    rig's robot never makes the daemon wait on either."""
    loop = asyncio.get_running_loop()
    assert isinstance(loop, asyncio.BaseEventLoop), "the stepped rig needs asyncio's own loop"
    for _ in range(SETTLE_ROUNDS):
        await asyncio.sleep(0)
        if not loop._ready:  # type: ignore[attr-defined]
            return


class SteppedClock:
    """A host clock that only :meth:`advance_to` moves."""

    def __init__(self, start_us: int = 1_000_000_000) -> None:
        self._now_us = start_us
        self._moved = asyncio.Event()

    def now_us(self) -> int:
        return self._now_us

    def advance_to(self, t_us: int) -> None:
        assert t_us >= self._now_us, "a host clock does not go back"
        self._now_us = t_us
        moved, self._moved = self._moved, asyncio.Event()
        moved.set()

    async def sleep(self, seconds: float) -> None:
        until_us = self._now_us + to_us(seconds)
        await asyncio.sleep(0)  # a sleep always lets the loop run, as asyncio's does
        while self._now_us < until_us:
            await self._moved.wait()


class SteppedRobot:
    """The robot's camera is a participant who reads each page as ``plan`` says (``gaze``:
    at the tablet for :data:`LOOK_FRAMES` frames after the page is shown, then at the
    robot's face; ``timeout``: elsewhere until the page goes; unplanned pages are read by
    gaze), looks at the calibration check's dot while it is shown, and at the robot's face
    otherwise. Every page shown is kept in :attr:`shown`, every sentence in :attr:`said`.

    ``own_clock`` with ``step_s`` and ``step_after``: capture times jump by ``step_s``
    from the ``step_after``-th frame after the first page on, as a robot's NTP can make
    them, while the frames keep arriving at their pace.

    ``broken_url``: a show of a URL that ends with it raises :class:`RuntimeError`, once,
    as a bug in a robot adapter would.

    Between sessions nobody reads, and the frames come at the camera's pace on the wall
    clock: an idle daemon does not spin the machine's cores."""

    comes_back = False

    def __init__(
        self,
        clock: SteppedClock,
        plan: dict[int, str] | None = None,
        *,
        own_clock: bool = False,
        step_s: float = 0.0,
        step_after: int = 0,
        broken_url: str | None = None,
    ) -> None:
        self.own_clock = own_clock
        self._broken_url = broken_url
        self.plan = dict(plan or {})
        self.shown: list[tuple[int, str]] = []
        """(the frame index it came before, the URL) for every page asked to be shown."""
        self.said: list[str] = []
        self.clock = clock
        self._step_us = to_us(step_s)
        self._step_after = step_after
        self._images = {grey: grey_frames(grey, 1)[0] for grey in (FACE_GREY, TABLET_GREY)}
        self._images[ELSEWHERE_GREY] = grey_frames(ELSEWHERE_GREY, 1)[0]
        self._start_us = clock.now_us()
        self._delivered = 0
        self._processed = 0
        self._progress = asyncio.Event()
        self._closed = asyncio.Event()
        self._speaking: list[tuple[int, asyncio.Future[None]]] = []
        """(the frames delivered at which it ends, its future) of each sentence under way."""
        self.held_back: Callable[[], int] = lambda: 0
        """Frames the daemon held back (a possible clock step): they are never processed."""
        self.in_session: Callable[[], bool] = lambda: True
        """Whether the daemon runs a session (or a calibration check) now."""

    def tap(self, result: FrameResult, image: Image) -> None:
        """The daemon's tap: one more frame went through inference."""
        self._processed += 1
        self._progress.set()

    async def connect(self) -> None:
        self._closed.clear()

    async def close(self) -> None:
        self._closed.set()
        for _, spoken in self._speaking:
            spoken.cancel()
        self._speaking.clear()

    async def frames(self) -> AsyncIterator[Frame]:
        period_us = to_us(1 / FPS)
        index = 0
        while not self._closed.is_set():
            capture_us = index * period_us
            self.clock.advance_to(self._start_us + capture_us + TRANSPORT_US)
            first = self.shown[0][0] if self.shown else None
            if self.own_clock and first is not None and index >= first + self._step_after:
                capture_us += self._step_us
            self._delivered += 1
            yield Frame(self._images[self._grey(index)], capture_us / 1e6, index)
            await self._until_taken()
            await settled()
            if self._speaking and self._speaking[0][0] <= self._delivered:
                _, spoken = self._speaking.pop(0)
                if not spoken.done():  # cancelled with the task that was saying it
                    spoken.set_result(None)
                await settled()  # what the session does after a sentence (show the page)
            if not self.in_session():
                await asyncio.sleep(1 / FPS)
            index += 1

    async def _until_taken(self) -> None:
        """Until every frame delivered was processed or held back, or the robot closed."""
        while not self._closed.is_set() and self._processed + self.held_back() < self._delivered:
            self._progress.clear()
            # A held-back frame is not signalled: looked at again after a short wait.
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.01):
                    await self._progress.wait()

    def _grey(self, index: int) -> int:
        if not self.shown or self.shown[-1][1] == "about:blank":
            return FACE_GREY
        since, url = self.shown[-1]
        if url.endswith(CHECK_TARGET):
            return TABLET_GREY
        if "page=" not in url:
            return FACE_GREY
        page = int(url.rsplit("page=", 1)[1])
        if self.plan.get(page, "gaze") == "timeout":
            return ELSEWHERE_GREY
        return TABLET_GREY if index - since < LOOK_FRAMES else FACE_GREY

    async def show_page(self, url: str) -> None:
        if self._broken_url is not None and url.endswith(self._broken_url):
            self._broken_url = None
            raise RuntimeError(f"a bug in the robot adapter, showing {url}")
        self.shown.append((self._delivered, url))

    async def say(self, text: str) -> None:
        """Speaking takes :data:`SAY_FRAMES` frames (a sentence's time on the camera's
        clock), as on a robot; it ends between two frames (see :meth:`frames`)."""
        self.said.append(text)
        spoken = asyncio.get_running_loop().create_future()
        self._speaking.append((self._delivered + SAY_FRAMES, spoken))
        await spoken

    def health(self) -> Health:
        return Health(not self._closed.is_set(), self._delivered, 0)


def stepped_daemon(
    config: Config, robot: SteppedRobot, clock: SteppedClock, estimator: Estimator | None = None
) -> Daemon:
    """The daemon of ``config`` with ``robot`` as its robot and ``clock`` as its host clock
    (``estimator``: the model of ``config`` by default)."""
    from gazed.service.daemon import Daemon

    daemon = Daemon(config, robot=robot, host=clock, estimator=estimator, taps=[robot.tap])
    robot.held_back = lambda: daemon.health().frames_rejected
    robot.in_session = lambda: any(daemon.status()[k] for k in ("session", "calibration"))
    return daemon


@contextlib.asynccontextmanager
async def stepped(
    config: Config,
    plan: dict[int, str] | None = None,
    *,
    estimator: Estimator | None = None,
    **robot: Any,
) -> AsyncIterator[tuple[Daemon, SteppedRobot, Subscriber]]:
    """A running daemon on a stepped robot reading as ``plan`` says (``robot``: the
    :class:`SteppedRobot`'s keywords), with a subscriber: (daemon, robot, subscriber)."""
    clock = SteppedClock()
    camera = SteppedRobot(clock, plan, **robot)
    daemon = stepped_daemon(config, camera, clock, estimator)
    async with running(daemon) as subscriber:
        yield daemon, camera, subscriber

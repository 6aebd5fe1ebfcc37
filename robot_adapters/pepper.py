"""Pepper over NAOqi (``qi``): the top camera, the tablet, the voice (``robot.adapter = "pepper"``).

Every ``qi`` call runs in a worker thread; a polling thread keeps the newest camera frame,
stamped with the robot's own timestamp, and reconnects with backoff when the robot goes
away. With ``robot.keep_still`` the head is held, so that the camera stays where the AOIs
were measured, and close restores the robot. docs/pepper.md says how to set one up.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import AsyncIterator
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import structlog

from robot_adapters.base import (
    AdapterError,
    Description,
    Frame,
    FrameGate,
    Health,
    Image,
    Probe,
    tcp_reach,
)
from robot_adapters.naoqi_login import Authenticators, read_password
from robot_adapters.settings import RobotSettings

log = structlog.get_logger("gazed.robot.pepper")

TOP_CAMERA = 0
VGA = 2
SPACES = {"bgr": 13, "rgb": 11}
SUBSCRIBER = "gazed"
BACKOFF_S = (0.1, 0.2, 0.5, 1.0)  # capped at 1 s: frames resume within about 1 s of return
CALL_TIMEOUT_S = 5.0
JOIN_TIMEOUT_S = 1.0  # a poll stuck in a call is released when close ends the session
RESTORE_TIMEOUT_S = 1.0
FIND_THE_ROBOT = (
    "is the robot on and on this network? Press Pepper's chest button once: it says its "
    "address; put it in robot.url (tcp://ADDRESS:9559; NAOqi 2.9: tcps://ADDRESS:9503)"
)
CHECK_NAOQI = (
    "this address is not the robot's NAOqi, or NAOqi is still booting: check robot.url's "
    "port (9559; NAOqi 2.9: tcps://ADDRESS:9503 with robot.user and a password) and that "
    "NAOqi has finished booting"
)


def decode_image(reply: Any) -> tuple[Image, float]:
    """A ``getImageRemote`` reply as a BGR image and its timestamp in seconds."""
    if reply is None or len(reply) < 7:
        raise ValueError(f"getImageRemote returned {type(reply).__name__}, not the image layout")
    width, height, layers, got_space = int(reply[0]), int(reply[1]), int(reply[2]), int(reply[3])
    data = reply[6]
    if isinstance(data, memoryview):
        data = data.tobytes()
    if not isinstance(data, bytes | bytearray):
        raise ValueError(f"image data is {type(data).__name__}, not a raw buffer")
    if layers != 3 or len(data) != width * height * layers:
        raise ValueError(f"image of {len(data)} bytes does not match {width}x{height}x{layers}")
    if got_space not in SPACES.values():
        raise ValueError(f"colour space {got_space}; gazed asks for kBGR (13) or kRGB (11)")
    image = np.frombuffer(bytes(data), dtype=np.uint8).reshape(height, width, 3)
    if got_space == SPACES["rgb"]:
        image = image[:, :, ::-1]
    return np.ascontiguousarray(image), int(reply[4]) + int(reply[5]) / 1e6


def _close_quietly(session: Any) -> None:
    with contextlib.suppress(Exception):
        session.close()


class PepperAdapter:
    """The robot over a ``qi`` session."""

    own_clock = True
    comes_back = True

    def __init__(
        self,
        url: str,
        *,
        fps: int = 10,
        color_space: str = "bgr",
        connect_timeout_s: float = 5.0,
        keep_still: bool = True,
        head: tuple[float, float] = (0.0, -0.1),
        user: str = "",
        password: str = "",
        password_file: str = "",
    ) -> None:
        """``password`` empty: ``GAZED_ROBOT_PASSWORD``, else the first line of
        ``password_file``, read when connecting (a file it cannot read is a failed
        connection that says so)."""
        self._url = url
        self._fps = fps
        self._space = SPACES[color_space]
        self._timeout = connect_timeout_s
        self._keep_still = keep_still
        self._head = head
        self._credentials = (user, password)
        self._password_file = password_file
        self._session: Any = None
        self._handle: str | None = None
        self._restore: list[tuple[str, str, tuple[Any, ...]]] = []
        self._held = False
        self._gate = FrameGate(f"pepper:{url}", size=(640, 480))
        self._lock = threading.Lock()
        self._latest: tuple[Image, float, int] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._connected = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._new: asyncio.Event | None = None
        self._closed = asyncio.Event()

    @classmethod
    def from_settings(cls, settings: RobotSettings) -> PepperAdapter:
        """The adapter the settings describe."""
        return cls(
            settings.url,
            fps=settings.fps,
            color_space=settings.color_space,
            connect_timeout_s=settings.connect_timeout_s,
            keep_still=settings.keep_still,
            head=(settings.head_yaw_rad, settings.head_pitch_rad),
            user=settings.user,
            password=settings.password,
            password_file=settings.password_file,
        )

    @classmethod
    def describe(cls, settings: RobotSettings) -> Description:
        """The robot at ``robot.url``, its tablet, and a probe of the address."""
        url, host = settings.url, ""
        with contextlib.suppress(ValueError):  # an address NAOqi refuses too, on connecting
            host = urlsplit(url).hostname or ""
        answered = f"something answers at {url}, but not as NAOqi"
        probe = Probe(lambda: _reach(url), FIND_THE_ROBOT, answered)
        return Description(url, CHECK_NAOQI, tablet=True, tablet_host=host, probe=probe)

    # --- blocking qi work, always in worker threads -------------------------------

    def _open(self) -> Any:
        import qi

        # libqi's own warnings and notices (no Application, the services it sees) go to
        # stdout, among gazed's logs: only its errors are news.
        qi.logging.setLevel(qi.logging.ERROR)
        session = qi.Session()
        if self._url.startswith("tcps://") and self._credentials[0]:
            user = self._credentials[0]
            password = read_password(self._credentials[1], self._password_file)
            session.setClientAuthenticatorFactory(Authenticators(user, password))
        future = session.connect(self._url, _async=True)
        try:
            future.value(int(self._timeout * 1000))
        except Exception as why:  # qi raises RuntimeError for timeouts and refusals alike
            # Closing a session whose connect is still pending (something that is not
            # NAOqi answered) can block for ever: in a thread of its own that nobody joins.
            threading.Thread(
                target=_close_quietly, args=(session,), name="gazed-qi-close", daemon=True
            ).start()
            raise AdapterError(
                f"robot.url = {self._url!r}: no NAOqi answered within {self._timeout:g} s ({why})"
            ) from None
        return session

    def _subscribe(self, session: Any) -> str:
        video = session.service("ALVideoDevice")
        # A crashed run leaves subscriptions behind, and a name takes only about six.
        with contextlib.suppress(Exception):
            for stale in video.getSubscribers():
                if str(stale).startswith(SUBSCRIBER):
                    video.unsubscribe(stale)
        return str(video.subscribeCamera(SUBSCRIBER, TOP_CAMERA, VGA, self._space, self._fps))

    def _hold_still(self, session: Any, *, first: bool) -> None:
        """Stop what moves the head and keep the tablet awake. The first time, remember how
        to undo it; after a reconnect (the robot may have rebooted) only apply it again.
        Services or calls the robot lacks are skipped with a warning."""
        if first:
            self._remember(session)
        calls: list[tuple[str, str, tuple[Any, ...]]] = [
            ("ALAutonomousLife", "setState", ("disabled",)),
            ("ALBasicAwareness", "pauseAwareness", ()),
            ("ALMotion", "setStiffnesses", ("Head", 1.0)),
            ("ALMotion", "setAngles", (["HeadYaw", "HeadPitch"], list(self._head), 0.1)),
            ("ALTabletService", "turnScreenOn", (True,)),
        ]
        for service_name, method, args in calls:
            try:  # bounded: a dead link must not hold up the daemon's shutdown
                call = getattr(session.service(service_name), method)
                call(*args, _async=True).value(int(RESTORE_TIMEOUT_S * 1000))
            except Exception as why:
                log.warning(
                    "cannot keep the robot still",
                    call=f"{service_name}.{method}",
                    why=_first_line(why),
                )

    def _remember(self, session: Any) -> None:
        """The undo of each step, recorded only for what can be read back."""
        readers: list[tuple[str, Any]] = [
            ("ALAutonomousLife", lambda s: ("setState", (s.getState(),))),
            (
                "ALBasicAwareness",
                lambda s: None if s.isAwarenessPaused() else ("resumeAwareness", ()),
            ),
            ("ALMotion", lambda s: ("setStiffnesses", ("Head", max(s.getStiffnesses("Head"))))),
        ]
        for service_name, read in readers:
            with contextlib.suppress(Exception):
                undo = read(session.service(service_name))
                if undo is not None:
                    self._restore.append((service_name, undo[0], undo[1]))

    def _undo(self, session: Any) -> None:
        for service_name, method, args in reversed(self._restore):
            try:  # bounded: a dead link must not hold up the daemon's shutdown
                call = getattr(session.service(service_name), method)
                call(*args, _async=True).value(int(RESTORE_TIMEOUT_S * 1000))
            except Exception as why:
                log.warning(
                    "cannot restore the robot", call=f"{service_name}.{method}", why=str(why)
                )
        self._restore.clear()

    def _start(self) -> None:
        session = self._open()
        if self._stop.is_set():  # closed while connecting: nobody would close this session
            with contextlib.suppress(Exception):
                session.close()
            return
        try:
            handle = self._subscribe(session)
            if self._keep_still:
                self._hold_still(session, first=not self._held)
                self._held = True
        except Exception as why:  # e.g. NAOqi still booting: "Cannot find service"
            with contextlib.suppress(Exception):
                session.close()
            raise AdapterError(
                f"robot.url = {self._url!r}: the robot is not ready ({_first_line(why)})"
            ) from None
        with self._lock:
            self._session, self._handle = session, handle
            self._connected = True

    def _poll(self) -> None:
        """Ask ``getImageRemote`` at the camera's rate and keep only the newest frame (a
        repeated timestamp is a repeat, dropped by the gate). When the robot goes away,
        report it and retry with backoff: frames resume by themselves when it is back."""
        period = 1.0 / self._fps
        failures = 0
        while not self._stop.is_set():
            started = time.monotonic()
            try:
                with self._lock:
                    session, handle = self._session, self._handle
                if session is None or handle is None:
                    self._start()
                    failures = 0
                    log.info("robot reconnected", url=self._url)
                    continue
                # Bounded: on a half-dead link the call would otherwise hang, and close with it.
                video = session.service("ALVideoDevice")
                reply = video.getImageRemote(handle, _async=True).value(int(CALL_TIMEOUT_S * 1000))
                image, stamp = decode_image(reply)
                if self._gate.check(image, stamp) is None:
                    with self._lock:
                        self._latest = (image, stamp, self._gate.received - 1)
                    self._signal()
            except AdapterError as why:  # reconnecting failed: back off below
                self._lost(why, failures)
                failures += 1
                continue
            except ValueError as why:  # a robot reply that is not an image
                self._gate.reject(str(why))
            except Exception as why:  # the robot went away (WiFi): report, back off, retry
                self._lost(why, failures)
                failures += 1
                continue
            self._stop.wait(max(0.0, period - (time.monotonic() - started)))

    def _lost(self, why: BaseException, failures: int) -> None:
        # _first_line, not str(why).splitlines()[0]: an empty message must not kill this thread.
        if self._connected:
            log.warning("robot lost, reconnecting", url=self._url, why=_first_line(why))
        elif failures == 0:
            log.info("reconnecting", url=self._url, why=_first_line(why))
        self._drop_session()
        self._stop.wait(BACKOFF_S[min(failures, len(BACKOFF_S) - 1)])

    def _drop_session(self) -> None:
        with self._lock:
            session, self._session, self._handle = self._session, None, None
            self._connected = False
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()

    def _signal(self) -> None:
        loop, new = self._loop, self._new
        if loop is not None and new is not None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(new.set)

    def _call(
        self, service: str, method: str, *args: Any, timeout_s: float = CALL_TIMEOUT_S
    ) -> Any:
        """One robot call with a bounded wait; any failure is one AdapterError line."""
        with self._lock:
            session = self._session
        if session is None:
            raise AdapterError(f"the robot is not connected: {service}.{method} was not sent")
        try:
            future = getattr(session.service(service), method)(*args, _async=True)
            return future.value(int(timeout_s * 1000))
        except Exception as why:
            raise AdapterError(f"{service}.{method} failed: {_first_line(why)}") from None

    def _shutdown(self) -> None:
        with self._lock:
            session, handle = self._session, self._handle
            self._session = self._handle = None
        if session is None:
            if self._restore:
                log.warning("the robot is away: its autonomous state was not restored")
            return
        with contextlib.suppress(Exception):
            if handle is not None:
                session.service("ALVideoDevice").unsubscribe(handle, _async=True).value(2000)
        self._undo(session)
        with contextlib.suppress(Exception):
            session.close()

    # --- the adapter protocol ------------------------------------------------------

    async def connect(self) -> None:
        """Connect, subscribe to the top camera, start polling."""
        self._loop = asyncio.get_running_loop()
        self._new = asyncio.Event()
        await asyncio.to_thread(self._start)
        self._thread = threading.Thread(target=self._poll, name="gazed-pepper-poll", daemon=True)
        self._thread.start()
        log.info("robot connected", url=self._url)

    async def close(self) -> None:
        """Stop polling, unsubscribe, restore the robot, close the session; safe twice."""
        self._closed.set()
        self._stop.set()
        self._signal()
        thread, self._thread = self._thread, None
        if thread is not None:
            await asyncio.to_thread(thread.join, JOIN_TIMEOUT_S)
        await asyncio.to_thread(self._shutdown)
        with self._lock:
            self._connected = False

    async def frames(self) -> AsyncIterator[Frame]:
        """The newest frame each time one arrives, until close (also while the robot is away)."""
        new = self._new
        if new is None:
            raise AdapterError("connect() the robot before reading frames")
        while not self._closed.is_set():
            await new.wait()
            new.clear()
            with self._lock:
                latest, self._latest = self._latest, None
            if latest is not None:
                yield Frame(*latest)

    async def show_page(self, url: str) -> None:
        """``ALTabletService.showWebview(url)``."""
        await asyncio.to_thread(self._call, "ALTabletService", "showWebview", url)

    async def say(self, text: str) -> None:
        """``ALTextToSpeech.say(text)``: returns when spoken."""
        # Speech takes time: about a second a word is plenty before giving up.
        timeout = CALL_TIMEOUT_S + len(text.split())
        await asyncio.to_thread(self._call, "ALTextToSpeech", "say", text, timeout_s=timeout)

    def health(self) -> Health:
        """Whether the robot answers now; the frame counters."""
        with self._lock:
            connected = self._connected
        return Health(connected, self._gate.received, self._gate.rejected)


async def _reach(url: str) -> str | None:
    """:func:`tcp_reach` at ``url``, qi's own warnings kept quiet: the caller says them."""
    with contextlib.suppress(ImportError):
        import qi

        qi.logging.setLevel(qi.logging.ERROR)
    parts = urlsplit(url)
    return await tcp_reach(parts.hostname or "", parts.port or 9559)  # NAOqi's port


def _first_line(why: BaseException) -> str:
    text = str(why).strip()
    return text.splitlines()[0] if text else type(why).__name__

"""A NAOqi-speaking fake Pepper (``gazed mock-robot``): a real ``qi`` server.

It hosts the services gazed calls (the camera, the tablet, the voice, memory, and those that
keep a robot still) and logs every call it receives as one JSON line. Faults for tests
(:class:`Faults`): close the connection after N seconds, stall the frames, serve the wrong
image size, step its clock. The README ("What works today") and docs/pepper.md, 6, say more.
"""

from __future__ import annotations

import contextlib
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from robot_adapters.call_log import CallLog

Image = npt.NDArray[np.uint8]

RESOLUTIONS = {0: (160, 120), 1: (320, 240), 2: (640, 480), 3: (1280, 960)}
COLOR_SPACES = {11: "RGB", 13: "BGR"}
MAX_SUBSCRIPTIONS = 6


@dataclass(frozen=True, slots=True)
class Faults:
    """Misbehaviour on demand."""

    close_after_s: float | None = None
    """Close the server this long after it starts listening."""
    stall_after_s: float | None = None
    """From then on, serve the same frame with the same timestamp."""
    wrong_size: bool = False
    """Serve images at half the subscribed resolution (with the header saying so)."""
    clock_step_after_s: float | None = None
    """This long after the first page is shown (in a session, however long the daemon took
    to start), stamp frames on a clock stepped by ``clock_step_s`` (an NTP step)."""
    clock_step_s: float = 0.0


def load_frames(source: Path, limit: int = 600) -> list[Image]:
    """The frames of a video file or an image folder (BGR), at most ``limit``; a
    ValueError names what is wrong with ``source`` (missing, or nothing readable in it)."""
    if not source.exists():  # OpenCV reads a missing file as one without frames
        raise ValueError(f"{source}: no such file (a video file or a folder of .jpg/.png)")
    if source.is_dir():
        files = sorted(p for p in source.iterdir() if p.suffix.lower() in {".jpg", ".png"})
        frames = [cv2.imread(str(p), cv2.IMREAD_COLOR) for p in files[:limit]]
    else:
        capture = cv2.VideoCapture(str(source))
        frames = []
        while len(frames) < limit:
            ok, frame = capture.read()
            if not ok:
                break
            frames.append(frame)
        capture.release()
    usable = [np.asarray(f, dtype=np.uint8) for f in frames if f is not None]
    if not usable:
        raise ValueError(f"{source}: no frames (a video file or a folder of .jpg/.png)")
    return usable


class _VideoDevice:
    """``ALVideoDevice``: frames from a video file or an image folder at a chosen rate, with
    the real ``getImageRemote`` layout and colour spaces, stamped on its own clock."""

    def __init__(self, frames: list[Image], fps: float, log: CallLog, faults: Faults) -> None:
        import qi

        self._qi = qi
        self.frames = frames
        self._fps = fps
        self._log = log
        self._faults = faults
        self._start = time.monotonic()
        self._epoch = time.time()
        self._first_page: float | None = None
        self._subs: dict[str, tuple[int, int, int]] = {}  # handle -> (camera, resolution, space)
        self._counter = 0
        self._lock = threading.Lock()

    def subscribeCamera(self, name: str, camera: int, resolution: int, space: int, fps: int) -> str:
        self._log("ALVideoDevice", "subscribeCamera", name, camera, resolution, space, fps)
        with self._lock:
            if sum(h.rsplit("_", 1)[0] == name for h in self._subs) >= MAX_SUBSCRIPTIONS:
                raise RuntimeError(f"{name}: too many subscriptions, unsubscribe first")
            handle = f"{name}_{self._counter}"
            self._counter += 1
            self._subs[handle] = (camera, resolution, space)
        return handle

    def page_shown(self) -> None:
        """The tablet was asked to show a page: the clock step's time runs from the first."""
        if self._first_page is None:
            self._first_page = time.monotonic()

    def unsubscribe(self, handle: str) -> bool:
        self._log("ALVideoDevice", "unsubscribe", handle)
        with self._lock:
            return self._subs.pop(handle, None) is not None

    def getSubscribers(self) -> list[str]:
        self._log("ALVideoDevice", "getSubscribers")
        with self._lock:
            return list(self._subs)

    def setParameter(self, camera: int, parameter: int, value: int) -> bool:
        self._log("ALVideoDevice", "setParameter", camera, parameter, value)
        return True

    def getImageRemote(self, handle: str) -> tuple[Any, ...]:
        self._log("ALVideoDevice", "getImageRemote", handle)
        with self._lock:
            if handle not in self._subs:
                raise RuntimeError("Camera Handle is empty")
            camera, resolution, space = self._subs[handle]
        elapsed = time.monotonic() - self._start
        if self._faults.stall_after_s is not None:
            elapsed = min(elapsed, self._faults.stall_after_s)
        index = int(elapsed * self._fps)
        frames = self.frames
        image = frames[index % len(frames)]
        width, height = RESOLUTIONS.get(resolution, (640, 480))
        if self._faults.wrong_size:
            width, height = width // 2, height // 2
        if (image.shape[1], image.shape[0]) != (width, height):
            image = np.asarray(cv2.resize(image, (width, height)), dtype=np.uint8)
        if COLOR_SPACES.get(space) == "RGB":
            image = np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), dtype=np.uint8)
        stamp = self._epoch + index / self._fps  # the camera's clock: one stamp per frame
        step_after, first_page = self._faults.clock_step_after_s, self._first_page
        shown_s = None if first_page is None else time.monotonic() - first_page
        if step_after is not None and shown_s is not None and shown_s >= step_after:
            stamp += self._faults.clock_step_s
        seconds = int(stamp)
        micros = round((stamp - seconds) * 1e6)
        return (
            width, height, 3, space, seconds, micros, bytearray(image.tobytes()),
            camera, -0.49, -0.38, 0.49, 0.38,
        )  # fmt: skip


def _bind_video(device: _VideoDevice) -> Any:
    """qi needs declared signatures: an untyped bytes return travels as its repr."""
    import qi

    class ALVideoDevice:
        @qi.bind(qi.String, [qi.String, qi.Int32, qi.Int32, qi.Int32, qi.Int32])
        def subscribeCamera(self, name: str, camera: int, res: int, space: int, fps: int) -> str:
            return device.subscribeCamera(name, camera, res, space, fps)

        @qi.bind(qi.Bool, [qi.String])
        def unsubscribe(self, handle: str) -> bool:
            return device.unsubscribe(handle)

        @qi.bind(qi.List(qi.String), [])
        def getSubscribers(self) -> list[str]:
            return device.getSubscribers()

        @qi.bind(qi.Bool, [qi.Int32, qi.Int32, qi.Int32])
        def setParameter(self, camera: int, parameter: int, value: int) -> bool:
            return device.setParameter(camera, parameter, value)

        @qi.bind("(iiiiiiriffff)", [qi.String])
        def getImageRemote(self, handle: str) -> tuple[Any, ...]:
            return device.getImageRemote(handle)

    return ALVideoDevice()


def _load(log: CallLog, url: str) -> None:
    """Fetch ``url`` as the tablet's browser would, and log what came back."""
    try:
        # bandit B310: only http(s) URLs get here, those gazed gave the tablet.
        with urllib.request.urlopen(url, timeout=5) as answer:  # nosec B310
            status = int(answer.status)
    except urllib.error.HTTPError as why:
        status = why.code
        why.close()  # it holds the answer's socket
    except OSError as why:
        log("tablet", "failed", url, str(why))
        return
    log("tablet", "loaded", url, status)


def _services(
    log: CallLog, seconds_per_word: float, tablet_loads: bool, page_shown: Callable[[], None]
) -> dict[str, Any]:
    """The other services: ``ALTabletService`` (records URLs and JavaScript; with
    ``tablet_loads`` it also fetches each URL shown, as the tablet's browser would, and logs
    the answer as a ``tablet`` ``loaded`` call), ``ALTextToSpeech`` (records text, takes
    ``seconds_per_word`` per word), ``ALMemory`` (``getData``, ``insertData``,
    ``raiseEvent``), and the calls that keep a robot still (``ALAutonomousLife``,
    ``ALBasicAwareness``, ``ALMotion``)."""
    import qi

    class ALTabletService:
        def __init__(self) -> None:
            self.onJSEvent = qi.Signal("(s)")

        @qi.bind(qi.Bool, [qi.String])
        def showWebview(self, url: str) -> bool:
            log("ALTabletService", "showWebview", url)
            page_shown()
            if tablet_loads and url.startswith(("http://", "https://")):
                threading.Thread(target=_load, args=(log, url), daemon=True).start()
            return True

        @qi.bind(qi.Bool, [qi.String])
        def loadUrl(self, url: str) -> bool:
            log("ALTabletService", "loadUrl", url)
            return True

        @qi.bind(qi.Bool, [])
        def hideWebview(self) -> bool:
            log("ALTabletService", "hideWebview")
            return True

        @qi.bind(qi.Void, [qi.String])
        def executeJS(self, script: str) -> None:
            log("ALTabletService", "executeJS", script)

        @qi.bind(qi.Void, [qi.Bool])
        def turnScreenOn(self, on: bool) -> None:
            log("ALTabletService", "turnScreenOn", on)

    class ALTextToSpeech:
        @qi.bind(qi.Void, [qi.String])
        def say(self, text: str) -> None:
            log("ALTextToSpeech", "say", text)
            time.sleep(seconds_per_word * len(text.split()))

        @qi.bind(qi.Void, [qi.String])
        def setLanguage(self, language: str) -> None:
            log("ALTextToSpeech", "setLanguage", language)

    class ALMemory:
        def __init__(self) -> None:
            self._data: dict[str, Any] = {}

        @qi.bind(qi.Dynamic, [qi.String])
        def getData(self, key: str) -> Any:
            log("ALMemory", "getData", key)
            return self._data.get(key)

        @qi.bind(qi.Void, [qi.String, qi.Dynamic])
        def insertData(self, key: str, value: Any) -> None:
            log("ALMemory", "insertData", key, value)
            self._data[key] = value

        @qi.bind(qi.Void, [qi.String, qi.Dynamic])
        def raiseEvent(self, key: str, value: Any) -> None:
            log("ALMemory", "raiseEvent", key, value)
            self._data[key] = value

    class ALAutonomousLife:
        def __init__(self) -> None:
            self._state = "solitary"

        @qi.bind(qi.String, [])
        def getState(self) -> str:
            log("ALAutonomousLife", "getState")
            return self._state

        @qi.bind(qi.Void, [qi.String])
        def setState(self, state: str) -> None:
            log("ALAutonomousLife", "setState", state)
            self._state = state

    class ALBasicAwareness:
        def __init__(self) -> None:
            self._paused = False

        @qi.bind(qi.Bool, [])
        def isAwarenessPaused(self) -> bool:
            log("ALBasicAwareness", "isAwarenessPaused")
            return self._paused

        @qi.bind(qi.Void, [])
        def pauseAwareness(self) -> None:
            log("ALBasicAwareness", "pauseAwareness")
            self._paused = True

        @qi.bind(qi.Void, [])
        def resumeAwareness(self) -> None:
            log("ALBasicAwareness", "resumeAwareness")
            self._paused = False

    class ALMotion:
        def __init__(self) -> None:
            self._stiffness = 0.0

        @qi.bind(qi.List(qi.Float), [qi.String])
        def getStiffnesses(self, names: str) -> list[float]:
            log("ALMotion", "getStiffnesses", names)
            return [self._stiffness, self._stiffness]

        @qi.bind(qi.Void, [qi.String, qi.Float])
        def setStiffnesses(self, names: str, stiffness: float) -> None:
            log("ALMotion", "setStiffnesses", names, stiffness)
            self._stiffness = stiffness

        @qi.bind(qi.Void, [qi.List(qi.String), qi.List(qi.Float), qi.Float])
        def setAngles(self, names: list[str], angles: list[float], speed: float) -> None:
            log("ALMotion", "setAngles", list(names), list(angles), speed)

    return {
        "ALTabletService": ALTabletService(),
        "ALTextToSpeech": ALTextToSpeech(),
        "ALMemory": ALMemory(),
        "ALAutonomousLife": ALAutonomousLife(),
        "ALBasicAwareness": ALBasicAwareness(),
        "ALMotion": ALMotion(),
    }


class MockRobot:
    """The fake Pepper; :meth:`start` listens, :meth:`close` stops (safe twice).
    ``tablet_loads``: the tablet fetches every page it is shown (``gazed check``'s tablet
    check sees the request arrive, as from a real tablet)."""

    def __init__(
        self,
        frames: list[Image],
        *,
        fps: float = 10.0,
        log: CallLog | None = None,
        faults: Faults | None = None,
        seconds_per_word: float = 0.0,
        tablet_loads: bool = False,
    ) -> None:
        self.log = log or CallLog()
        self._tablet_loads = tablet_loads
        self._frames = frames
        self._fps = fps
        self._faults = faults or Faults()
        self._seconds_per_word = seconds_per_word
        self._session: Any = None
        self._device: _VideoDevice | None = None
        self._timer: threading.Timer | None = None
        self.services: dict[str, Any] = {}
        self._ids: dict[str, int] = {}
        self.url = ""

    def start(self, listen: str = "tcp://127.0.0.1:0") -> str:
        """Listen on ``listen`` and register the services; returns the address to connect to."""
        import qi

        # libqi's own lines (no Application, each service registered) go to stdout, among
        # gazed's: only its errors are news.
        qi.logging.setLevel(qi.logging.ERROR)
        session = qi.Session()
        session.listenStandalone(listen)
        device = _VideoDevice(self._frames, self._fps, self.log, self._faults)
        self._device = device
        self.services = {
            "ALVideoDevice": _bind_video(device),
            **_services(self.log, self._seconds_per_word, self._tablet_loads, device.page_shown),
        }
        for name, service in self.services.items():
            self._ids[name] = session.registerService(name, service)
        self._session = session
        self.url = session.endpoints()[0]
        if self._faults.close_after_s is not None:
            self._timer = threading.Timer(self._faults.close_after_s, self.close)
            self._timer.daemon = True
            self._timer.start()
        return str(self.url)

    def set_frames(self, frames: list[Image]) -> None:
        """Serve these frames from now on (a test's participant changing what the camera sees)."""
        if not frames:
            raise ValueError("set_frames needs at least one frame")
        self._frames = frames
        if self._device is not None:
            self._device.frames = frames

    def close(self) -> None:
        """Stop serving; safe twice."""
        timer, self._timer = self._timer, None
        if timer is not None and timer is not threading.current_thread():
            timer.cancel()
        session, self._session = self._session, None
        if session is not None:
            # Unregister and drop the service objects (their qi.Signals included) before the
            # session closes: qi objects alive at interpreter exit can abort the process.
            for name in list(self.services):
                with contextlib.suppress(Exception):
                    session.unregisterService(self._ids[name])
            self.services.clear()
            session.close()

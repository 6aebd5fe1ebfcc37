"""A webcam (or any ``cv2.VideoCapture`` source) as the robot's camera.

A grabbing thread reads the camera continuously and keeps only the newest frame, so nothing
queues behind a slow consumer; the capture time is the host's monotonic clock at the grab.
Pages go to a browser under the camera, through the page server; ``say`` uses espeak-ng when
it is installed. configs/webcam.toml says how to set one up.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import threading
import time
from collections.abc import AsyncIterator
from pathlib import Path

import cv2
import numpy as np
import structlog

from robot_adapters.base import AdapterError, Description, Frame, FrameGate, Health, Image
from robot_adapters.settings import RobotSettings

log = structlog.get_logger("gazed.robot.webcam")

JOIN_TIMEOUT_S = 2.0


FIND_A_CAMERA = (
    "list the cameras with `ls /dev/video*` or `v4l2-ctl --list-devices` and set "
    "robot.camera to one's index or path; to be allowed to open it, join the video group "
    "(`sudo usermod -aG video $USER`, then log in again); in Docker, pass the device "
    "(`docker run --device /dev/video0 ...`)"
)
"""How to find a video device and be allowed to open it: the end of every open error."""
FIX = "ls /dev/video*, v4l2-ctl --list-devices; sudo usermod -aG video $USER (docs/pepper.md)"
"""The same, in short: what to check when the camera does not open."""


def _open(camera: str) -> cv2.VideoCapture:
    """A device index (``"0"``) or a path, opened; one AdapterError line that says why not
    and how to find and permit a camera. OpenCV's own warnings on the way are kept quiet:
    the error says it better."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        capture = cv2.VideoCapture(int(camera)) if camera.isdigit() else cv2.VideoCapture(camera)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if not capture.isOpened():
        capture.release()
        raise AdapterError(f"robot.camera = {camera!r} cannot be opened: {_why_not(camera)}")
    return capture


def _why_not(camera: str) -> str:
    """Why ``camera`` did not open, as far as the file system tells, and what to do."""
    device = Path(f"/dev/video{camera}" if camera.isdigit() else camera)
    if not camera.isdigit() and not camera.startswith("/dev/"):
        if not device.exists():
            return 'no such file (a device index such as "0", a device path or a video file)'
        return "not a video OpenCV can read"
    if not device.exists():
        return f"no camera at {device}: {FIND_A_CAMERA}"
    if not os.access(device, os.R_OK | os.W_OK):
        return f"{device} is there, but this user may not use it: {FIND_A_CAMERA}"
    return f"{device} did not open (another program may hold it): {FIND_A_CAMERA}"


class WebcamAdapter:
    """Frames from ``cv2.VideoCapture(index or path)``, newest first."""

    # Its clock is the host's.
    own_clock = False
    comes_back = False

    def __init__(self, camera: str) -> None:
        self._camera = camera
        self._capture: cv2.VideoCapture | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._latest: tuple[Image, float] | None = None
        self._ended = False
        self._new: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closed = asyncio.Event()
        self._gate = FrameGate(f"webcam:{camera}")
        self.shown: list[str] = []
        """Every URL asked to be shown, in order (the page server shows them)."""

    @classmethod
    def from_settings(cls, settings: RobotSettings) -> WebcamAdapter:
        """The adapter the settings describe, its camera already open: the daemon builds it
        before it says "ready", and connects it only afterwards, so a camera that cannot be
        opened stops the start instead of failing a service that said it was ready."""
        adapter = cls(settings.camera)
        adapter._capture = _open(settings.camera)
        return adapter

    @classmethod
    def describe(cls, settings: RobotSettings) -> Description:
        """The camera ``robot.camera`` names; the pages are shown in a browser here."""
        return Description(f"camera {settings.camera}", FIX)

    async def connect(self) -> None:
        """Open the camera (unless :meth:`from_settings` has) and start grabbing."""
        capture = self._capture
        if capture is None:
            capture = await asyncio.to_thread(_open, self._camera)
        # A file stands in for a camera at the file's rate; a device paces itself.
        is_file = Path(self._camera).is_file()
        period = 1.0 / (capture.get(cv2.CAP_PROP_FPS) or 10.0) if is_file else 0.0
        self._capture = capture
        self._loop = asyncio.get_running_loop()
        self._new = asyncio.Event()
        self._thread = threading.Thread(
            target=self._grab, args=(capture, period), name="gazed-webcam-grab", daemon=True
        )
        self._thread.start()
        log.info("webcam opened", camera=self._camera)

    def _grab(self, capture: cv2.VideoCapture, period: float) -> None:
        next_at = time.monotonic()
        try:
            while not self._stop.is_set():
                ok, frame = capture.read()
                t = time.monotonic()
                if not ok:
                    return
                with self._lock:
                    self._latest = (np.asarray(frame, dtype=np.uint8), t)
                self._signal()
                if period:
                    next_at += period
                    self._stop.wait(max(0.0, next_at - time.monotonic()))
        finally:  # the end of the source, an error or close: frames() must not wait on
            self._ended = True
            self._signal()

    def _signal(self) -> None:
        loop, new = self._loop, self._new
        if loop is not None and new is not None:
            with contextlib.suppress(RuntimeError):  # the loop closed under us
                loop.call_soon_threadsafe(new.set)

    async def close(self) -> None:
        """Stop grabbing and release the camera; safe twice."""
        self._closed.set()
        self._stop.set()
        self._signal()
        thread, self._thread = self._thread, None
        if thread is not None:
            await asyncio.to_thread(thread.join, JOIN_TIMEOUT_S)
        capture, self._capture = self._capture, None
        if thread is not None and thread.is_alive():
            # A read is stuck in the driver: releasing under it could crash the process.
            log.warning("webcam read stuck; the device is left open", camera=self._camera)
        elif capture is not None:
            await asyncio.to_thread(capture.release)

    async def frames(self) -> AsyncIterator[Frame]:
        """The newest frame each time one arrives; ends when the source ends or on close."""
        new = self._new
        if new is None:
            raise AdapterError("connect() the webcam before reading frames")
        while not self._closed.is_set():
            with self._lock:
                finished = self._ended and self._latest is None
            if finished:  # checked before waiting: a wake-up may have come already
                return
            await new.wait()
            new.clear()
            with self._lock:
                latest, self._latest = self._latest, None
            if latest is None:
                continue
            image, t = latest
            if self._gate.check(image, t) is None:
                yield Frame(image, t, self._gate.received - 1)

    async def show_page(self, url: str) -> None:
        """Record the page; the daemon's page server shows it on /tablet."""
        self.shown.append(url)
        log.info("page", url=url)

    async def say(self, text: str) -> None:
        """Speak with espeak-ng when installed, otherwise log; returns when done."""
        espeak = shutil.which("espeak-ng")
        if espeak is None:
            log.info("say", text=text, tts="none installed (espeak-ng)")
            return
        try:
            process = await asyncio.create_subprocess_exec(
                espeak,
                "--",
                text,
                stdout=asyncio.subprocess.DEVNULL,
                stderr=asyncio.subprocess.DEVNULL,
            )
        except OSError as why:
            raise AdapterError(f"{espeak}: cannot start ({why.strerror})") from None
        try:
            await process.wait()
        except asyncio.CancelledError:  # a stop mid-sentence: do not leave it talking
            with contextlib.suppress(ProcessLookupError):
                process.kill()
            raise

    def health(self) -> Health:
        """Connected while grabbing; the frame counters."""
        connected = self._thread is not None and not self._ended
        return Health(connected, self._gate.received, self._gate.rejected)

"""A video file or a folder of images as the robot's camera (``robot.adapter = "file"``).

Frames are paced at the video's own rate, at ``robot.rate_hz``, or as fast as the consumer
takes them; their capture times are the frame index over that rate (so a replay of the
same file is exact). Decoding runs in a worker thread. The end of the file ends the stream,
unless ``robot.loop``. Pages and speech are logged: there is no tablet and no voice.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from pathlib import Path

import cv2
import numpy as np
import structlog

from robot_adapters.base import AdapterError, Description, Frame, FrameGate, Health, Image
from robot_adapters.settings import RobotSettings

log = structlog.get_logger("gazed.robot.file")

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp"}
VGA = (640, 480)


class _Source:
    """Blocking frame reading from a video or an image folder (run in a thread)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.images: list[Path] | None = None
        self.capture: cv2.VideoCapture | None = None
        self.index = 0

    def open(self) -> float:
        """Open the source; returns its own rate in Hz (0 when it has none)."""
        if self.path.is_dir():
            self.images = sorted(
                p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
            )
            if not self.images:
                raise AdapterError(f"robot.video = {str(self.path)!r}: a folder with no images")
            return 0.0
        if not self.path.is_file():
            raise AdapterError(f"robot.video = {str(self.path)!r}: no such file or folder")
        capture = cv2.VideoCapture(str(self.path))
        if not capture.isOpened():
            raise AdapterError(f"robot.video = {str(self.path)!r}: cannot be opened as a video")
        self.capture = capture
        return float(capture.get(cv2.CAP_PROP_FPS) or 0.0)

    def read(self) -> Image | None:
        """The next frame, None at the end."""
        if self.images is not None:
            if self.index >= len(self.images):
                return None
            image = cv2.imread(str(self.images[self.index]), cv2.IMREAD_COLOR)
            self.index += 1
            if image is None:
                raise AdapterError(f"{self.images[self.index - 1]}: not an image OpenCV can read")
            return np.asarray(image, dtype=np.uint8)
        assert self.capture is not None
        ok, frame = self.capture.read()
        return np.asarray(frame, dtype=np.uint8) if ok else None

    def rewind(self) -> None:
        self.index = 0
        if self.capture is not None:
            self.capture.set(cv2.CAP_PROP_POS_FRAMES, 0)

    def close(self) -> None:
        if self.capture is not None:
            self.capture.release()
            self.capture = None


class FileAdapter:
    """Frames from a file; pages and speech are logged."""

    # Its clock is the frame index (ahead of the host at pace = "fast").
    own_clock = False
    comes_back = False

    def __init__(
        self,
        path: Path,
        *,
        pace: str = "source",
        rate_hz: float = 10.0,
        loop: bool = False,
        resize: bool = False,
    ) -> None:
        self._source = _Source(path)
        self._pace = pace
        self._rate_hz = rate_hz
        self._loop = loop
        self._resize = resize
        self._gate = FrameGate(f"file:{path.name}")
        self._rate = rate_hz
        self._connected = False
        self._closed = asyncio.Event()
        # Reading and releasing never overlap: a read runs in a worker thread, and OpenCV
        # must not release a capture that another thread is reading.
        self._io = asyncio.Lock()
        self.shown: list[str] = []
        """Every URL asked to be shown, in order."""

    @classmethod
    def from_settings(cls, settings: RobotSettings) -> FileAdapter:
        """The adapter the settings describe."""
        if not settings.video:
            raise AdapterError(
                'robot.video is empty: robot.adapter = "file" needs a video or folder'
            )
        return cls(
            Path(settings.video),
            pace=settings.pace,
            rate_hz=settings.rate_hz,
            loop=settings.loop,
            resize=settings.resize,
        )

    @classmethod
    def describe(cls, settings: RobotSettings) -> Description:
        """The video (or folder) ``robot.video`` names; no tablet."""
        return Description(settings.video, "check robot.video: a video file or a folder of images")

    async def connect(self) -> None:
        """Open the file."""
        own = await asyncio.to_thread(self._source.open)
        # Capture times use the video's own rate unless a fixed one is asked for; "fast"
        # changes the pacing only.
        self._rate = own if own > 0 and self._pace != "fixed" else self._rate_hz
        self._connected = True
        log.info("file source opened", path=str(self._source.path), rate_hz=self._rate)

    async def close(self) -> None:
        """Stop the stream and release the file; safe twice."""
        self._closed.set()
        async with self._io:
            if self._connected:
                self._connected = False
                await asyncio.to_thread(self._source.close)

    async def frames(self) -> AsyncIterator[Frame]:
        """The file's frames, paced, with capture times index / rate."""
        if not self._connected:
            raise AdapterError("connect() the file adapter before reading frames")
        start = time.monotonic()
        index = 0
        while not self._closed.is_set():
            image = await self._read()
            if image is None:
                return
            if self._resize and (image.shape[1], image.shape[0]) != VGA:
                image = np.asarray(
                    cv2.resize(image, VGA, interpolation=cv2.INTER_AREA), dtype=np.uint8
                )
            t_capture = index / self._rate
            index += 1
            if self._pace != "fast":
                delay = start + t_capture - time.monotonic()
                if delay > 0:
                    # asyncio.timeout, not wait_for: on 3.11 wait_for can swallow a
                    # cancellation that meets the close.
                    try:
                        async with asyncio.timeout(delay):
                            await self._closed.wait()
                        return
                    except TimeoutError:
                        pass
            if self._gate.check(image, t_capture) is None:
                yield Frame(image, t_capture, self._gate.received - 1)

    async def _read(self) -> Image | None:
        """The next frame (from the start again when looping); None at the end or closed."""
        async with self._io:
            if not self._connected:
                return None
            image = await asyncio.to_thread(self._source.read)
            if image is None and self._loop:
                await asyncio.to_thread(self._source.rewind)
                image = await asyncio.to_thread(self._source.read)
            return image

    async def show_page(self, url: str) -> None:
        """Note the page (there is no tablet)."""
        self.shown.append(url)
        log.info("page", url=url)

    async def say(self, text: str) -> None:
        """Log the sentence (there is no voice)."""
        log.info("say", text=text)

    def health(self) -> Health:
        """Connected while open; the frame counters."""
        return Health(self._connected, self._gate.received, self._gate.rejected)

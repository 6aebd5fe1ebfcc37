"""Every session written as it happens: one folder, append-only, flushed twice a second.

The folder holds ``config.toml`` (the configuration as run), ``meta.json`` (who, what,
with which model) and ``session.jsonl``, one JSON record per line in the order things
happened. Times are integer microseconds on the frame clock (``*_us``), as the core
compares them, so a replay can reproduce the live decisions exactly. The first record
(``start``) carries the format version and the parameters. Records are buffered in memory
and written by a worker thread at least every :data:`FLUSH_S`; a ``kill -9`` loses at
most that much, a clean shutdown nothing. With ``recording.frames`` the camera frames
are kept as JPEG under ``frames/``.
"""

from __future__ import annotations

import asyncio
import json
import threading
from collections import deque
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import IO, Any

import cv2
import numpy as np
import numpy.typing as npt
import structlog

from gazed.errors import OutputError, OverwriteError
from gazed.record.schema import FORMAT_VERSION, Record

log = structlog.get_logger("gazed.recorder")

FLUSH_S = 0.5
STREAM = "session.jsonl"


class Recorder:
    """One session's recording; :meth:`write` never blocks, :meth:`run` flushes.

    Records are taken from the buffer inside the writing thread, under its lock, so a
    flush that is cancelled or overtaken loses nothing and keeps the order.
    """

    def __init__(self, folder: Path, *, frames: bool = False) -> None:
        self.folder = folder
        self._keep_frames = frames
        # deques: the loop appends, the writer thread pops, each atomic: nothing is lost
        # whenever the two meet.
        self._lines: deque[str] = deque()
        self._images: deque[tuple[str, npt.NDArray[np.uint8]]] = deque()
        self._io = threading.Lock()
        # Its own thread: a busy default executor (robot calls) must not delay a flush.
        self._writer = ThreadPoolExecutor(1, thread_name_prefix="gazed-recorder")
        self._stream: IO[str] | None = None
        self._failed = False
        self.records = 0
        """Records so far; each carries its number ``n``, so a gap would show."""

    @classmethod
    def create(
        cls,
        root: Path,
        session: str,
        *,
        config_toml: str,
        meta: Mapping[str, Any],
        frames: bool = False,
    ) -> Recorder:
        """Make the session's folder (it must not exist) and write the config and metadata."""
        folder = root / session
        try:
            folder.mkdir(parents=True, exist_ok=False)
            (folder / "config.toml").write_text(config_toml, encoding="utf-8")
            (folder / "meta.json").write_text(
                json.dumps({"format": FORMAT_VERSION, **meta}, indent=2) + "\n", encoding="utf-8"
            )
            recorder = cls(folder, frames=frames)
            recorder._stream = (folder / STREAM).open("a", encoding="utf-8")
            if frames:
                (folder / "frames").mkdir()
        except FileExistsError:
            raise OverwriteError(f"{folder}: exists already") from None
        except OSError as why:
            raise OutputError(f"{folder}: cannot write the recording: {why.strerror}") from None
        return recorder

    def write(self, record: Record) -> None:
        """Append one record, made by :mod:`gazed.record.schema` (written at the next flush)."""
        fields = {"type": record.kind.value, "n": self.records, **record.fields}
        self._lines.append(json.dumps(fields, allow_nan=False) + "\n")
        self.records += 1

    def frame_image(self, seq: int, image: npt.NDArray[np.uint8]) -> None:
        """Keep a camera frame, when ``recording.frames`` asks for it."""
        if self._keep_frames:
            self._images.append((f"{seq:08d}.jpg", image))

    async def run(self) -> None:
        """Flush every :data:`FLUSH_S` until cancelled."""
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(FLUSH_S)
            await loop.run_in_executor(self._writer, self._flush)

    async def close(self) -> None:
        """Write everything still buffered and close the stream."""
        await asyncio.get_running_loop().run_in_executor(self._writer, self.finish)

    def finish(self) -> None:
        """Write everything and close, at once (offline writers: simulated sessions)."""
        self._flush()
        with self._io:
            stream, self._stream = self._stream, None
            if stream is not None:
                stream.close()
        self._writer.shutdown(wait=False)

    def _flush(self) -> None:
        with self._io:
            lines = [self._lines.popleft() for _ in range(len(self._lines))]
            images = [self._images.popleft() for _ in range(len(self._images))]
            try:
                for name, image in images:
                    ok, jpeg = cv2.imencode(".jpg", image)
                    if ok:
                        (self.folder / "frames" / name).write_bytes(jpeg.tobytes())
                if self._stream is not None and lines:
                    self._stream.write("".join(lines))
                    self._stream.flush()
            except (OSError, ValueError) as why:  # disk full, or closed under us
                if not self._failed:
                    log.error("recording write failed", folder=str(self.folder), why=str(why))
                self._failed = True

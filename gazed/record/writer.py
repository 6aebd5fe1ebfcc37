"""Every session written as it happens: one folder, append-only, flushed twice a second.

A worker thread writes the buffered records every :data:`FLUSH_S` and syncs them at every
page boundary (:meth:`Recorder.checkpoint`); a write that fails ends the recording, cut back
to its last complete record (:attr:`Recorder.error` says why, :meth:`Recorder.run` returns).
docs/recording.md says what the folder holds, and "Safety" what a crash or a full disk costs.
"""

from __future__ import annotations

import asyncio
import errno
import io
import json
import os
import shutil
import threading
from collections import deque
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, BinaryIO, TextIO

import cv2
import numpy as np
import numpy.typing as npt
import structlog

from gazed.errors import OutputError, OverwriteError
from gazed.logs import worth_logging
from gazed.record.schema import FORMAT_VERSION, Record

log = structlog.get_logger("gazed.recorder")

FLUSH_S = 0.5
"""Seconds between flushes: what a ``kill -9`` loses at most (a clean shutdown, nothing)."""
STREAM = "session.jsonl"
IMAGES_QUEUED = 64
"""The most camera frames waiting to be written (``recording.frames``); more are dropped."""
FOLDER_MODE = 0o700
FILE_MODE = 0o600
TRANSIENT = frozenset({errno.EMFILE, errno.ENFILE})
"""Errors that pass (no descriptor free now): never taken for a failed recording."""


def private_folder(folder: Path, *, exist_ok: bool) -> None:
    """Make ``folder`` (and its missing parents) readable by its owner only."""
    missing = [p for p in (folder, *folder.parents) if not p.exists()]
    folder.mkdir(mode=FOLDER_MODE, parents=True, exist_ok=exist_ok)
    for made in missing:  # mkdir's mode passes through the umask; parents get none
        os.chmod(made, FOLDER_MODE)


def private_file(path: Path) -> int:
    """A new file, readable and writable by its owner only: its descriptor, for writing."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, FILE_MODE)
    os.fchmod(fd, FILE_MODE)  # the umask may have taken bits off; never added any
    return fd


def private_output(path: Path) -> BinaryIO:
    """``path`` opened to be written anew (made, or emptied when it is there), readable and
    writable by its owner only whatever the umask: for what is derived from a recording
    (the report's tables and figures, annotations), which is as private as the recording."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, FILE_MODE)
    try:
        os.fchmod(fd, FILE_MODE)  # a file already there keeps its mode through O_CREAT
    except OSError:
        os.close(fd)
        raise
    return os.fdopen(fd, "wb")


def private_text(path: Path) -> TextIO:
    """:func:`private_output` for UTF-8 text, line ends written as given (as :mod:`csv`
    wants them)."""
    return io.TextIOWrapper(private_output(path), encoding="utf-8", newline="")


def _write_file(path: Path, data: bytes) -> None:
    fd = private_file(path)
    try:
        _write_all(fd, data)
    finally:
        os.close(fd)


def _write_all(fd: int, data: bytes) -> int:
    """Write all of ``data``; an :class:`OSError` carries how much went out (``written``)."""
    view = memoryview(data)
    done = 0
    while done < len(view):
        try:
            done += os.write(fd, view[done:])
        except OSError as why:
            why.written = done  # type: ignore[attr-defined]
            raise
    return done


def check_room(root: Path, min_free_mb: int) -> None:
    """Check the recording folder ``root`` (or, not made yet, the folder it will be made
    in) is writable with at least ``min_free_mb`` free; :class:`OutputError` in one line
    otherwise."""
    what = f"recording.dir {str(root)!r}"
    base = next(p for p in (root, *root.absolute().parents) if p.exists())
    try:
        if not base.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, f"{base} is not a folder")
        probe = base / f".gazed-probe-{os.getpid()}"
        os.close(private_file(probe))
        probe.unlink()
        free_mb = shutil.disk_usage(base).free // 2**20
    except OSError as why:
        why_text = why.strerror or str(why)
        raise OutputError(f"{what}: cannot write the recording there: {why_text}") from None
    if free_mb < min_free_mb:
        raise OutputError(
            f"{what}: {free_mb} MB free, recording.min_free_mb asks for {min_free_mb} MB"
        )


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
        self._fd: int | None = None
        self._size = 0
        """Bytes of the stream written, every one of them a complete record."""
        self.error: str | None = None
        """Why the recording stopped being written, None while it writes."""
        self.records = 0
        """Records so far; each carries its number ``n``, so a gap would show."""
        self.images_dropped = 0
        """Camera frames not kept: :data:`IMAGES_QUEUED` were waiting already, or one could
        not be written."""
        self._sync_again = False
        """Whether the last folder sync found no descriptor free: the next flush syncs."""
        self._unsynced = 0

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
            private_folder(folder, exist_ok=False)
            _write_file(folder / "config.toml", config_toml.encode())
            meta_json = json.dumps({"format": FORMAT_VERSION, **meta}, indent=2) + "\n"
            _write_file(folder / "meta.json", meta_json.encode())
            recorder = cls(folder, frames=frames)
            recorder._fd = private_file(folder / STREAM)
            if frames:
                private_folder(folder / "frames", exist_ok=False)
        except FileExistsError:
            raise OverwriteError(f"{folder}: exists already") from None
        except OSError as why:
            raise OutputError(f"{folder}: cannot write the recording: {why.strerror}") from None
        return recorder

    @property
    def ok(self) -> bool:
        """Whether everything so far was written."""
        return self.error is None

    def write(self, record: Record) -> None:
        """Append one record, made by :mod:`gazed.record.schema` (written at the next flush)."""
        fields = {"type": record.kind.value, "n": self.records, **record.fields}
        self._lines.append(json.dumps(fields, allow_nan=False) + "\n")
        self.records += 1

    def frame_image(self, seq: int, image: npt.NDArray[np.uint8]) -> None:
        """Keep a camera frame, when ``recording.frames`` asks for it (dropped and counted
        while :data:`IMAGES_QUEUED` wait)."""
        if not self._keep_frames:
            return
        if len(self._images) >= IMAGES_QUEUED:
            self.images_dropped += 1
            return
        self._images.append((f"{seq:08d}.jpg", image))

    def checkpoint(self) -> None:
        """Write what is buffered and sync it to the disk, soon (a page boundary): returns
        at once, the writer thread does it in order."""
        if self.error is None and self._fd is not None:
            self._writer.submit(self._flush, sync=True)

    async def run(self) -> None:
        """Flush every :data:`FLUSH_S` until cancelled; returns when a write failed."""
        loop = asyncio.get_running_loop()
        while self.error is None:
            await asyncio.sleep(FLUSH_S)
            await loop.run_in_executor(self._writer, self._flush)

    async def close(self) -> None:
        """Write everything still buffered, sync it and close the stream."""
        await asyncio.get_running_loop().run_in_executor(self._writer, self.finish)

    def finish(self) -> None:
        """Write everything, sync and close, at once (offline writers: simulated sessions)."""
        self._flush(sync=True)
        with self._io:
            fd, self._fd = self._fd, None
            if fd is not None:
                os.close(fd)
        self._writer.shutdown(wait=False)

    def _flush(self, *, sync: bool = False) -> None:
        with self._io:
            lines = [self._lines.popleft() for _ in range(len(self._lines))]
            images = [self._images.popleft() for _ in range(len(self._images))]
            if self.error is not None or self._fd is None:
                return  # nothing more is written after a failure: the stream ends whole
            sync = sync or self._sync_again
            try:
                # The records first: an image that cannot be written must not cost a line.
                self._append("".join(lines).encode())
                if sync:
                    os.fsync(self._fd)
                    self._sync_folder()
            except OSError as why:  # disk full, file too large, I/O error, read-only
                self._failed(why)
                return
            for name, image in images:
                self._write_image(name, image)

    def _write_image(self, name: str, image: npt.NDArray[np.uint8]) -> None:
        """Keep one camera frame; one that cannot be written is counted in
        :attr:`images_dropped` (the records it goes with are written already)."""
        ok, jpeg = cv2.imencode(".jpg", image)
        try:
            if not ok:
                raise OSError(errno.EINVAL, "the image could not be encoded")
            _write_file(self.folder / "frames" / name, jpeg.tobytes())
        except OSError as why:
            self.images_dropped += 1
            if worth_logging(self.images_dropped):
                log.warning(
                    "a camera frame could not be kept",
                    why=why.strerror or str(why),
                    images_dropped=self.images_dropped,
                )

    def _sync_folder(self) -> None:
        """Sync the folder's entries; out of descriptors (a passing state: ``EMFILE``,
        ``ENFILE``), the sync is tried again at the next flush instead of failing the
        recording (the stream itself is synced already)."""
        try:
            _sync_folder(self.folder)
        except OSError as why:
            if why.errno not in TRANSIENT:
                raise
            self._unsynced += 1
            if worth_logging(self._unsynced):
                log.warning(
                    "out of file descriptors: the recording's folder is synced later",
                    why=why.strerror,
                    times=self._unsynced,
                )
            self._sync_again = True
        else:
            self._sync_again = False

    def _append(self, data: bytes) -> None:
        """Append whole records; one cut short by a failing write is taken back, so the
        stream ends with its last complete record."""
        assert self._fd is not None
        try:
            self._size += _write_all(self._fd, data)
        except OSError as why:
            written = getattr(why, "written", 0)
            whole = data.rfind(b"\n", 0, written) + 1
            self._size += whole
            if whole < written:
                try:
                    os.ftruncate(self._fd, self._size)
                except OSError as truncating:
                    log.error("recording cut mid-record", why=str(truncating))
            raise

    def _failed(self, why: OSError) -> None:
        self.error = f"{self.folder}: {why.strerror or why}"
        log.error("recording write failed", folder=str(self.folder), why=self.error)


def _sync_folder(folder: Path) -> None:
    """Sync a folder's entries (the files made in it) to the disk."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)

"""``gazed analyze``: the vision path run offline over a video or a session's frames.

The frames come from a video file or a recording's own ``frames/``, the pages from the
session's recording; the result is a new recording whose decisions are the core's on the
new angles. A kept frame that is not analysed is counted (:class:`Skipped`).
docs/recording.md, "Analysing a session afterwards", says the rest.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from gazed.checksum import sha256_of
from gazed.config import Config
from gazed.errors import RecordingError, VideoError
from gazed.record.annotations import write_annotations
from gazed.record.offline import OfflineSession, write_recording
from gazed.record.paths import inside, safe_name
from gazed.record.reader import RecordedFrame, Recording
from gazed.record.schema import Kind, Measured
from gazed.record.trace import AngleRow
from gazed.study.replay import replay_recording
from gazed.vision.estimator import Estimator, finite
from gazed.vision.images import MAX_BYTES, MAX_PIXELS, Image, Skip, read_jpeg


@dataclass
class Skipped:
    """A recording's kept frame files that were not analysed, by why."""

    too_large: int = 0
    """Over :data:`~gazed.vision.images.MAX_PIXELS` pixels (or ``MAX_BYTES`` bytes)."""
    undecodable: int = 0
    """Not a JPEG, or one that cannot be decoded."""
    unrecorded: int = 0
    """Named for no frame record of the recording (its ``seq``)."""

    @property
    def total(self) -> int:
        return self.too_large + self.undecodable + self.unrecorded

    def summary(self) -> str:
        """One line for the user."""
        width = int(MAX_PIXELS**0.5)
        return (
            f"{self.total} frame files skipped: {self.too_large} too large (allowed: at most "
            f"{width}x{width} pixels and {MAX_BYTES // 2**20} MiB), {self.undecodable} not "
            f"a JPEG that decodes, {self.unrecorded} with no frame record"
        )


def video_frames(path: Path, start_us: int) -> Iterator[tuple[int, int, Image]]:
    """(capture time, index, image) of every frame of a video; a video whose frames are
    over :data:`~gazed.vision.images.MAX_PIXELS` is refused before one is decoded."""
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise VideoError(f"{path}: cannot be opened as a video")
    fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
    width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
    height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
    if not fps > 0:
        capture.release()
        raise VideoError(f"{path}: the video does not say its frame rate")
    if width * height > MAX_PIXELS:
        capture.release()
        side = int(MAX_PIXELS**0.5)
        raise VideoError(
            f"{path}: frames of {width}x{height} pixels; allowed: at most {MAX_PIXELS} "
            f"pixels ({side}x{side})"
        )
    index = 0
    try:
        while True:
            ok, image = capture.read()
            if not ok:
                return
            yield start_us + round(index * 1e6 / fps), index, np.asarray(image, dtype=np.uint8)
            index += 1
    finally:
        capture.release()


def frame_total(source: Path) -> int | None:
    """How many frames there are to analyse in a video file or a recording (its frame
    files), for a progress bar; None when the video does not say."""
    if source.is_dir():
        return sum(1 for _ in (source / "frames").glob("*.jpg"))
    capture = cv2.VideoCapture(str(source))
    try:
        total = int(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    finally:
        capture.release()
    return total if total > 0 else None


def recorded_frames(recording: Recording, skipped: Skipped) -> Iterator[tuple[int, int, Image]]:
    """(capture time, seq, image) of a recording's kept frames; those not analysed are
    counted in ``skipped``."""
    folder = recording.folder / "frames"
    if not folder.is_dir():
        raise RecordingError(
            f"{recording.folder}: has no frames/ (record with recording.frames = true, or "
            "give the session's video)"
        )
    times = {int(r["seq"]): int(r["t_us"]) for r in recording.of(Kind.FRAME) if "seq" in r}
    for path in sorted(folder.glob("*.jpg")):
        seq = int(path.stem) if path.stem.isascii() and path.stem.isdigit() else None
        if seq is None or seq not in times:
            skipped.unrecorded += 1
            continue
        try:
            image = read_jpeg(path)
        except OSError as why:
            raise RecordingError(f"{path}: cannot be read ({why.strerror})") from None
        if image is Skip.TOO_LARGE:
            skipped.too_large += 1
        elif image is Skip.UNDECODABLE:
            skipped.undecodable += 1
        else:
            yield times[seq], seq, image


def analyze(
    frames: Iterator[tuple[int, int, Image]],
    pages_from: Recording,
    *,
    config: Config,
    estimator: Estimator,
    out: Path,
    name: str,
    progress: Callable[[int], None] | None = None,
    skipped: Skipped | None = None,
) -> Path:
    """Estimate every frame, run the core with the session's pages, write the recording
    ``out/name`` (``name`` made safe: it comes from a recording, see :func:`analysed_name`);
    ``skipped``: what :func:`recorded_frames` skipped, kept in its ``meta.json``."""
    name = safe_name(name)
    inside(out, name)
    rows: list[AngleRow] = []
    measured: list[Measured] = []
    previous = -1
    for count, (t_us, seq, image) in enumerate(frames, start=1):
        if t_us <= previous:
            continue  # a repeated capture time is a repeated frame
        previous = t_us
        started = time.perf_counter()
        estimate = finite(estimator.estimate(image, t_us / 1e6))
        took = (time.perf_counter() - started) * 1e3
        rows.append(AngleRow(t_us, estimate.yaw_deg, estimate.pitch_deg, estimate.eye_m))
        measured.append(Measured.of(seq, estimate, {**estimate.timings_ms, "total": took}))
        if progress is not None:
            progress(count)
    if not rows:
        raise VideoError("gazed analyze: no frames to analyse")
    session = _decide(rows, measured, pages_from, config)
    folder = write_recording(
        out,
        name,
        config,
        session,
        participant=pages_from.participant,
        pages=pages_from.pages,
        condition=pages_from.condition,
        timeouts_us=pages_from.timeouts_us,
        meta={
            "provider": estimator.provider,
            "model": _model_meta(config),
            "analysed_from": str(pages_from.folder),
            **({} if skipped is None else {"frames_skipped": asdict(skipped)}),
        },
        measured=measured,
    )
    # Whatever the truth is (annotations, marks, or a button session's presses), the new
    # recording keeps it: it has no marks of its own, and a video may be annotated later.
    truth = pages_from.ground_truth()
    if truth:
        write_annotations(folder / "annotations.csv", truth)
    return folder


def analysed_name(recording: Recording) -> str:
    """The name of the recording analysed from ``recording``: its session's, made safe (a
    recording's text never names a file outside ``--out``), and ``-analysed``."""
    return f"{safe_name(recording.session)}-analysed"


def _model_meta(config: Config) -> dict[str, str] | None:
    """The model file and its sha256, as a live recording has them."""
    path = Path(config.model.path)
    if not path.is_file():
        return None
    return {"path": str(path), "sha256": config.model.sha256 or sha256_of(path)}


def _decide(
    rows: list[AngleRow], measured: list[Measured], pages_from: Recording, config: Config
) -> OfflineSession:
    """The core over the new angles, with the session's pages (as a replay does)."""
    frames = [
        RecordedFrame.of(
            row.t_us,
            row.yaw_deg,
            row.pitch_deg,
            row.eye_m,
            yaw_spread=m.yaw_spread,
            pitch_spread=m.pitch_spread,
        )
        for row, m in zip(rows, measured, strict=True)
    ]
    result = replay_recording(pages_from, config, frames=frames)
    return OfflineSession(rows, result.events, {}, result.samples)


def start_of(recording: Recording) -> int:
    """The capture time a session's video most likely starts at: its first frame."""
    frames = recording.of(Kind.FRAME)
    if frames:
        return int(frames[0]["t_us"])
    shown_us = recording.first_shown_us
    return 0 if shown_us is None else shown_us

"""The frame pipeline: capture from the robot, the latest-frame slot, inference on a worker
thread, each result handed to a sink (the sessions), with the timings and health of it all.

Every frame is stamped on the frame clock as it arrives (:class:`gazed.core.clock.CaptureTimes`);
what that finds (a step in the robot's clock) is logged here and recorded in the session's
recording (docs/architecture.md, "How a frame goes from the camera to the robot's command").
"""

from __future__ import annotations

import asyncio
import errno
import statistics
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Protocol

import structlog

from gazed.core.clock import CaptureTimes, ClockSteps, FrameClock
from gazed.core.labels import LabelledSample
from gazed.core.timebase import to_s, to_us
from gazed.record import schema
from gazed.record.schema import Record
from gazed.record.writer import Recorder
from gazed.service.host_clock import HostClock
from gazed.service.latest_slot import LatestSlot
from gazed.vision.estimator import Estimator, GazeEstimate, finite
from robot_adapters.base import Frame, Image, RobotAdapter, retried

# The daemon's logger: these lines have always been the daemon's.
log = structlog.get_logger("gazed.daemon")

STALL_S = 10.0
"""An inference call running longer than this means the stage no longer answers."""
TAKE_TIMEOUT_S = 1.0
CONNECT_RETRY_S = (0.5, 1.0, 2.0, 5.0)
DESCRIPTORS_RETRY_S = (0.1, 0.5, 1.0, 2.0)
"""The waits before a frame read that ran out of file descriptors is tried again."""
TIMING_WINDOW = 50
RATE_WINDOW_S = 5.0
"""The span over which health counts the frames processed per second."""


@dataclass(frozen=True, slots=True)
class FrameResult:
    """What the inference stage hands the session for one frame."""

    t_us: int
    """Capture time on the frame clock."""
    seq: int
    estimate: GazeEstimate
    received_us: int
    """Host time when the frame arrived (the daemon's host clock, microseconds)."""

    def record(
        self,
        sample: LabelledSample,
        *,
        page: int | None,
        latency_ms: float,
        timings_ms: dict[str, float] | None = None,
        late: bool = False,
    ) -> Record:
        """The frame's record, labelled ``sample``: its raw angles, what the vision path
        measured (``timings_ms``, the estimator's own by default) and its latency."""
        estimate = self.estimate
        timings = estimate.timings_ms if timings_ms is None else timings_ms
        return schema.frame(
            sample,
            yaw_raw=estimate.yaw_deg,
            pitch_raw=estimate.pitch_deg,
            eye=estimate.eye_m,
            page=page,
            late=late,
            measured=schema.Measured.of(self.seq, estimate, timings),
            received_us=self.received_us,
            latency_ms=latency_ms,
        )


def frame_now_s(clock: FrameClock, host: HostClock) -> float | None:
    """Now on the frame clock (``host`` under it), in seconds; None before the first frame."""
    t_us = clock.frame_time_or_none(host.now_us())
    return None if t_us is None else to_s(t_us)


class FrameSink(Protocol):
    """Where the pipeline hands each frame's result."""

    @property
    def recorder(self) -> Recorder | None:
        """The recording under way now, None when there is none."""
        ...

    def on_frame(self, result: FrameResult, image: Image) -> None:
        """One frame's result, with the image it came from."""
        ...


class Pipeline:
    """Runs :meth:`capture` and :meth:`inference` (two stages of the daemon's TaskGroup)."""

    def __init__(
        self,
        robot: RobotAdapter,
        estimator: Estimator,
        executor: ThreadPoolExecutor,
        clock: FrameClock,
        sink: FrameSink,
        *,
        host: HostClock,
        taps: Sequence[Callable[[FrameResult, Image], None]] = (),
    ) -> None:
        self._robot = robot
        self._host = host
        """Stamps each frame's arrival and counts the frame rate."""
        self._taps = tuple(taps)
        """Who else sees each processed frame after the sink (the console's preview)."""
        self._estimator = estimator
        self._executor = executor
        self._sink = sink
        # Only a robot's own clock steps (NTP): a file's or a webcam's never does.
        self._times = CaptureTimes(clock, ClockSteps() if robot.own_clock else None)
        self._slot: LatestSlot[tuple[Frame, int, int]] = LatestSlot()
        """(frame, host receive time, capture time on the continuous clock)."""
        self._inference_ms: deque[float] = deque(maxlen=TIMING_WINDOW)
        """The latest frames' inference times, for health."""
        self._processed_us: deque[int] = deque()
        """When each frame of the last :data:`RATE_WINDOW_S` was handed on (host clock)."""
        self._first_processed_us: int | None = None
        self._busy_since: float | None = None
        self._beat = time.monotonic()

    async def capture(self) -> None:
        """Connect, then offer every frame to the slot until the camera stream ends."""
        robot = self._robot
        if robot.comes_back:
            await retried(robot.connect, CONNECT_RETRY_S, "connect")
        else:  # a video file or a webcam does not come back by waiting
            await robot.connect()
        failures = 0
        while True:
            try:
                async for frame in robot.frames():
                    failures = 0
                    self._take(frame)
            except OSError as why:
                # Out of file descriptors (a flood of connections): a passing shortage,
                # waited out, never the end of the service.
                if why.errno not in {errno.EMFILE, errno.ENFILE}:
                    raise
                delay_s = DESCRIPTORS_RETRY_S[min(failures, len(DESCRIPTORS_RETRY_S) - 1)]
                failures += 1
                log.warning(
                    "a frame read ran out of file descriptors: retrying",
                    error=why.strerror,
                    retry_s=delay_s,
                    failures=failures,
                )
                await asyncio.sleep(delay_s)
                continue
            break
        log.warning("the camera stream ended; pages now advance by their watchdog")

    def _take(self, frame: Frame) -> None:
        """Stamp a frame on the frame clock and offer it to the slot."""
        received = self._host.now_us()
        stamp = self._times.stamp(received, to_us(frame.t_capture_s))
        if stamp.t_us is None:  # a possible step in the robot's clock: held back
            return
        if stamp.step_us:
            log.warning(
                "the robot's clock stepped: capture times corrected", step_s=to_s(stamp.step_us)
            )
            recorder = self._sink.recorder
            if recorder is not None:
                recorder.write(schema.clock_step(self._times.correction_us, host_us=received))
        self._slot.put((frame, received, stamp.t_us))

    async def inference(self) -> None:
        """Take the newest frame, estimate its gaze on the worker thread, hand it on."""
        loop = asyncio.get_running_loop()
        estimator = self._estimator
        while True:
            self._beat = time.monotonic()
            item = await self._slot.take(TAKE_TIMEOUT_S)
            if item is None:
                continue
            frame, received, t_capture_us = item
            self._busy_since = time.monotonic()
            try:
                estimate = await loop.run_in_executor(
                    self._executor, estimator.estimate, frame.image, to_s(t_capture_us)
                )
            except Exception:  # one bad frame must not end the service
                log.exception("inference failed on a frame", seq=frame.seq)
                continue
            finally:
                self._busy_since = None
            estimate = finite(estimate)
            self._inference_ms.append(sum(estimate.timings_ms.values()))
            now_us = self._host.now_us()
            self._processed_us.append(now_us)
            if self._first_processed_us is None:
                self._first_processed_us = now_us
            self._forget_processed(now_us)
            result = FrameResult(t_capture_us, frame.seq, estimate, received)
            self._sink.on_frame(result, frame.image)
            for tap in self._taps:
                tap(result, frame.image)

    def _fps_processed(self, now_us: int) -> float:
        """Frames handed on per second over the window, or over the time since the first
        one (at least a second) while that is shorter."""
        if self._first_processed_us is None:
            return 0.0
        since_s = max(to_s(now_us - self._first_processed_us), 1.0)
        return round(len(self._forget_processed(now_us)) / min(RATE_WINDOW_S, since_s), 2)

    def _forget_processed(self, now_us: int) -> deque[int]:
        """The frames handed on in the last :data:`RATE_WINDOW_S`, older ones dropped."""
        processed = self._processed_us
        oldest_kept = now_us - to_us(RATE_WINDOW_S)
        while processed and processed[0] <= oldest_kept:
            processed.popleft()
        return processed

    def stages_answer(self) -> bool:
        """Whether the inference stage is alive (waiting for frames counts, as while the
        robot is away)."""
        now = time.monotonic()
        busy = self._busy_since
        return now - self._beat < STALL_S + TAKE_TIMEOUT_S and (
            busy is None or now - busy < STALL_S
        )

    def health(self) -> dict[str, Any]:
        """The health event's fields."""
        robot = self._robot.health()
        timings = self._inference_ms
        return {
            "frames_in": robot.frames_received,
            "frames_rejected": robot.frames_rejected + self._times.held_back,
            "frames_skipped": self._slot.skipped,
            "inference_ms": round(statistics.median(timings), 3) if timings else None,
            "fps_processed": self._fps_processed(self._host.now_us()),
            "provider": self._estimator.provider,
            "robot_connected": robot.connected,
        }

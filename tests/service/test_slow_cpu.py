"""A slow CPU degrades, never breaks: at 2-3 frames processed a second (the fp32 model on a
2-core AVX2 laptop), the latest frame wins and a session still completes pages by gaze."""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from gazed.service.daemon import Daemon
from gazed.service.pipeline import RATE_WINDOW_S
from gazed.vision.estimator import Estimator, GazeEstimate, estimator_from_config
from gazed.vision.preprocess import Image
from tests.support.live import live_config, running, start_session
from tests.support.live import participant as reader
from tests.support.streams import until

pytestmark = pytest.mark.needs_qi

FRAME_S = 0.3
"""What each frame's inference takes: about a 2-core AVX2 laptop's fp32 L2CS."""


class SlowEstimator:
    """The rig's real estimator, held to at least :data:`FRAME_S` a frame."""

    def __init__(self, inner: Estimator) -> None:
        self._inner = inner
        self.provider = f"{inner.provider} held to {FRAME_S} s a frame"
        self.frames = 0
        self._lock = threading.Lock()

    def estimate(self, image_bgr: Image, t_capture_s: float) -> GazeEstimate:
        start = time.monotonic()
        estimate = self._inner.estimate(image_bgr, t_capture_s)
        time.sleep(max(0.0, FRAME_S - (time.monotonic() - start)))
        with self._lock:
            self.frames += 1
        return estimate


async def test_pages_are_read_by_gaze_at_three_frames_a_second(tmp_path: Path, robot: Any) -> None:
    # The paper's windows (1 s each, so 3 samples or so in each), a reader who looks at the
    # tablet for 3 s, and deadlines no reading on a loaded machine comes near.
    config = live_config(
        tmp_path, robot.url, 2, "detector.w_e=1.0", "detector.w_d=1.0", timeouts={1: 30, 2: 30}
    )
    slow = SlowEstimator(estimator_from_config(config))
    daemon = Daemon(config, estimator=slow)
    async with running(daemon) as subscriber:
        reading = asyncio.create_task(reader(robot, {1: "gaze", 2: "gaze"}, look_s=3.0))
        try:
            session = await start_session(daemon.control.endpoint, participant="slow")
            await until(lambda: bool(daemon.finished_sessions), 60)
        finally:
            reading.cancel()
        health = subscriber.of("health")[-1]
    live = daemon.finished_sessions[0]
    assert [(a.page, a.reason.value) for a in live.advances] == [(1, "gaze"), (2, "gaze")]
    assert live.session_id == session
    # The robot sends FPS frames a second and inference takes FRAME_S: most are skipped
    # (latest frame wins), none waits in a queue, and health says how many are processed.
    assert health["frames_skipped"] > 0
    # Frames at least FRAME_S apart: at most 1 + RATE_WINDOW_S / FRAME_S in the window.
    assert 0 < health["fps_processed"] <= (1 + RATE_WINDOW_S / FRAME_S) / RATE_WINDOW_S
    assert slow.frames < health["frames_in"]

"""The pipeline (gazed/service/pipeline.py) on a video source whose read runs out of
descriptors: the read is retried, and the stream goes on to its end."""

from __future__ import annotations

import asyncio
import errno
import os
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from gazed.core.clock import FrameClock
from gazed.record.writer import Recorder
from gazed.service.host_clock import MONOTONIC
from gazed.service.pipeline import FrameResult, Pipeline
from gazed.vision.estimator import GazeEstimate
from robot_adapters.base import Frame, Health, Image
from tests.support.streams import until


class _StarvedRobot:
    """A video source whose frame read runs out of descriptors once, then goes on."""

    comes_back = False
    own_clock = False

    def __init__(self, frames: int) -> None:
        self._frames = frames
        self.reads = 0

    async def connect(self) -> None:
        """Nothing to open."""

    async def close(self) -> None:
        """Nothing to close."""

    async def frames(self) -> AsyncIterator[Frame]:
        """Two frames, EMFILE, then the rest (a new read starts where the last stopped)."""
        image = np.zeros((4, 4, 3), np.uint8)
        while self.reads < self._frames:
            if self.reads == 2 and not hasattr(self, "_starved"):
                self._starved = True
                raise OSError(errno.EMFILE, os.strerror(errno.EMFILE))
            seq = self.reads
            self.reads += 1
            yield Frame(image, 1.0 + seq / 10, seq)
            await asyncio.sleep(0)

    async def show_page(self, url: str) -> None:
        """No tablet."""

    async def say(self, text: str) -> None:
        """No voice."""

    def health(self) -> Health:
        return Health(connected=True, frames_received=self.reads, frames_rejected=0)


class _Sink:
    recorder: Recorder | None = None

    def __init__(self) -> None:
        self.seqs: list[int] = []

    def on_frame(self, result: FrameResult, image: Image) -> None:
        self.seqs.append(result.seq)


class _Estimator:
    provider = "test"

    def estimate(self, image_bgr: Image, t_capture_s: float) -> GazeEstimate:
        return GazeEstimate(0.0, 0.0, timings_ms={})


async def test_a_frame_read_out_of_descriptors_is_retried() -> None:
    robot = _StarvedRobot(6)
    sink = _Sink()
    with ThreadPoolExecutor(1) as executor:
        pipeline = Pipeline(
            robot, _Estimator(), executor, FrameClock(10_000_000), sink, host=MONOTONIC
        )
        inference = asyncio.create_task(pipeline.inference())
        try:
            await asyncio.wait_for(pipeline.capture(), 30)  # ends with the stream, not EMFILE
            await until(lambda: bool(sink.seqs) and sink.seqs[-1] == 5)
        finally:
            inference.cancel()
            await asyncio.gather(inference, return_exceptions=True)
    assert robot.reads == 6

"""The console's camera preview: a small JPEG of a frame with the face box and the gaze drawn.

The pipeline offers every frame (:meth:`Preview.offer`, on the event loop, no copy, no
work); at most :data:`PREVIEW_FPS` times a second, and only while a console is open, the
newest is drawn and encoded, on a worker thread, at :data:`PREVIEW_WIDTH` pixels wide: the
pipeline never waits for it.
"""

from __future__ import annotations

import math

import cv2

from gazed.core.geometry import gaze_direction
from gazed.vision.estimator import GazeEstimate
from robot_adapters.base import Image

PREVIEW_FPS = 5.0
PREVIEW_WIDTH = 320
JPEG_QUALITY = 70
FACE_COLOUR = (80, 200, 80)
"""BGR."""
GAZE_COLOUR = (40, 40, 230)


class Preview:
    """The newest frame offered and its estimate, until it is drawn."""

    def __init__(self) -> None:
        self._newest: tuple[Image, GazeEstimate] | None = None

    def offer(self, image: Image, estimate: GazeEstimate) -> None:
        """The newest frame (kept by reference: a frame's array is never written again)."""
        self._newest = (image, estimate)

    def take(self) -> tuple[Image, GazeEstimate] | None:
        """The newest frame since the last take, None when no new one came."""
        newest, self._newest = self._newest, None
        return newest


def render(image: Image, estimate: GazeEstimate, signs: tuple[int, int] = (1, 1)) -> bytes:
    """The frame at :data:`PREVIEW_WIDTH` with the face box and an arrow along the gaze (the
    raw angles with ``signs``, ``gaze.yaw_sign`` and ``gaze.pitch_sign``, in the camera's
    frame: the arrow is the gaze direction's part across the image), as JPEG."""
    height, width = image.shape[:2]
    scale = PREVIEW_WIDTH / width if width else 1.0
    small = cv2.resize(
        image, (PREVIEW_WIDTH, max(1, round(height * scale))), interpolation=cv2.INTER_AREA
    )
    if small.ndim == 2:
        small = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)
    face = estimate.face
    if face is not None:
        x0, y0, x1, y1 = (round(v * scale) for v in face.box)
        cv2.rectangle(small, (x0, y0), (x1, y1), FACE_COLOUR, 2)
        centre = ((x0 + x1) / 2, (y0 + y1) / 2)
        length = max(x1 - x0, y1 - y0)
    else:
        centre = (small.shape[1] / 2, small.shape[0] / 2)
        length = small.shape[1] / 4
    if estimate.yaw_deg is not None and estimate.pitch_deg is not None:
        yaw = math.radians(signs[0] * estimate.yaw_deg)
        pitch = math.radians(signs[1] * estimate.pitch_deg)
        across_x, across_y, _ = gaze_direction(yaw, pitch)
        dx, dy = length * across_x, length * across_y
        start = (round(centre[0]), round(centre[1]))
        end = (round(centre[0] + dx), round(centre[1] + dy))
        cv2.arrowedLine(small, start, end, GAZE_COLOUR, 2, tipLength=0.2)
    ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError("the preview could not be encoded as JPEG")
    return bytes(jpeg)

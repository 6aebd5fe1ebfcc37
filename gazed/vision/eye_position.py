"""The eyes' position in the camera frame from a face's landmarks (``geometry.eye = "face"``).

The distance follows from the pinhole model and a 63 mm inter-pupillary distance:
``z = fx * IPD / d`` for eye centres ``d`` pixels apart, and the midpoint between the eyes
is back-projected at that depth. A turned head shortens ``d`` and so overestimates the
distance (by 1/cos of the head's yaw): about 6 % at 20 degrees.
"""

from __future__ import annotations

import math

from gazed.config import CameraConfig
from gazed.core.geometry import Vec3
from gazed.vision.faces import Face

IPD_M = 0.063
MIN_EYE_DISTANCE_PX = 2.0


def eye_position(face: Face, camera: CameraConfig) -> Vec3 | None:
    """The point between the eyes in C, metres; None without usable eye landmarks."""
    eyes = face.eyes
    if eyes is None:
        return None
    (rx, ry), (lx, ly) = eyes
    d = math.hypot(lx - rx, ly - ry)
    if d < MIN_EYE_DISTANCE_PX:
        return None
    z = camera.fx * IPD_M / d
    u, v = (rx + lx) / 2, (ry + ly) / 2
    return ((u - camera.cx) * z / camera.fx, (v - camera.cy) * z / camera.fy, z)

"""Gaze direction in the camera frame and its projection onto the robot plane (algorithm.md, 1, 4).

The camera frame C is OpenCV's: x to the image's right, y down, z out of the lens towards the
participant, metres. Angles here are radians, after ``gaze.yaw_sign`` / ``gaze.pitch_sign``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Matrix3 = tuple[Vec3, Vec3, Vec3]

IDENTITY: Matrix3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
ROTATION_TOLERANCE = 1e-6
PARALLEL_EPSILON = 1e-9


def gaze_direction(yaw_rad: float, pitch_rad: float) -> Vec3:
    """The unit gaze direction in C: ``[-cos p sin y, -sin p, -cos p cos y]``.

    This is the paper's eq. 1 taken into C by ``diag(-1, 1, -1)``: at yaw = pitch = 0 the
    person looks straight into the camera, positive pitch looks up, positive yaw towards
    the camera's left.
    """
    cos_p = math.cos(pitch_rad)
    return (-cos_p * math.sin(yaw_rad), -math.sin(pitch_rad), -cos_p * math.cos(yaw_rad))


def gaze_angles(direction: Vec3) -> tuple[float, float]:
    """The inverse of :func:`gaze_direction`: (yaw, pitch) in radians of any non-zero vector."""
    dx, dy, dz = direction
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    if norm == 0.0:
        raise ValueError("a gaze direction cannot be the zero vector")
    pitch = math.asin(max(-1.0, min(1.0, -dy / norm)))
    yaw = math.atan2(-dx, -dz)
    return yaw, pitch


def rotation_problem(matrix: Sequence[Sequence[float]]) -> str | None:
    """Why ``matrix`` is not a proper rotation (orthonormal, determinant +1), or None if it is."""
    if len(matrix) != 3 or any(len(row) != 3 for row in matrix):
        return "must be 3 rows of 3 numbers"
    for i in range(3):
        for j in range(3):
            dot = sum(matrix[k][i] * matrix[k][j] for k in range(3))
            if abs(dot - (1.0 if i == j else 0.0)) > ROTATION_TOLERANCE:
                return "must be orthonormal (its columns unit length and mutually orthogonal)"
    if abs(_determinant(matrix) - 1.0) > ROTATION_TOLERANCE:
        return "must have determinant +1 (a rotation, not a reflection)"
    return None


def _determinant(m: Sequence[Sequence[float]]) -> float:
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


@dataclass(frozen=True, slots=True)
class PlanePose:
    """The robot plane: ``rotation`` is R_s (its columns are the plane's x, y axes and normal
    in C), ``origin_m`` is T_s in C."""

    rotation: Matrix3 = IDENTITY
    origin_m: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        problem = rotation_problem(self.rotation)
        if problem is not None:
            raise ValueError(f"plane rotation {problem}")

    def to_camera(self, x_m: float, y_m: float) -> Vec3:
        """The point (x, y) of the plane, in C."""
        r, t = self.rotation, self.origin_m
        return (
            t[0] + r[0][0] * x_m + r[0][1] * y_m,
            t[1] + r[1][0] * x_m + r[1][1] * y_m,
            t[2] + r[2][0] * x_m + r[2][1] * y_m,
        )


class PlaneProjector:
    """Intersects a line of sight with the plane and expresses the hit in plane coordinates."""

    __slots__ = ("_ax", "_ay", "_n", "_t")

    def __init__(self, pose: PlanePose) -> None:
        r = pose.rotation
        self._ax = (r[0][0], r[1][0], r[2][0])
        self._ay = (r[0][1], r[1][1], r[2][1])
        self._n = (r[0][2], r[1][2], r[2][2])
        self._t = pose.origin_m

    def __call__(self, eye_m: Vec3, direction: Vec3) -> tuple[float, float] | None:
        """The plane point seen from ``eye_m`` along ``direction``, or None if the line of
        sight is parallel to the plane or points away from it."""
        nx, ny, nz = self._n
        dx, dy, dz = direction
        denom = nx * dx + ny * dy + nz * dz
        if abs(denom) < PARALLEL_EPSILON:
            return None
        ox, oy, oz = eye_m
        tx, ty, tz = self._t
        s = (nx * (tx - ox) + ny * (ty - oy) + nz * (tz - oz)) / denom
        if s <= 0.0:
            return None
        # p3 - T_s, then R_s^T applied: the first two rows of R_s^T are its first two columns.
        px = ox + s * dx - tx
        py = oy + s * dy - ty
        pz = oz + s * dz - tz
        ax, ay = self._ax, self._ay
        return (
            ax[0] * px + ax[1] * py + ax[2] * pz,
            ay[0] * px + ay[1] * py + ay[2] * pz,
        )

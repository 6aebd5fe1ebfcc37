"""Areas of interest on the robot plane and the mapping M(p) of the paper (algorithm.md, 5)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class Aoi(StrEnum):
    """The label of one frame: one of the three AOIs, or ``none`` when the frame has no gaze."""

    TABLET = "tablet"
    FACE = "face"
    ELSEWHERE = "elsewhere"
    NONE = "none"


@dataclass(frozen=True, slots=True)
class Rect:
    """An axis-aligned rectangle on the plane, metres; bounds are inclusive."""

    x_min: float
    y_min: float
    x_max: float
    y_max: float

    def __post_init__(self) -> None:
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError(f"rectangle needs x_min < x_max and y_min < y_max, got {self}")

    @property
    def centre(self) -> tuple[float, float]:
        """The rectangle's middle point (x, y)."""
        return (self.x_min + self.x_max) / 2, (self.y_min + self.y_max) / 2

    def contains(self, x: float, y: float) -> bool:
        """Whether the point lies in the rectangle or on its border."""
        return self.x_min <= x <= self.x_max and self.y_min <= y <= self.y_max


class AoiMap:
    """The paper's M(p): tablet first, then face, then elsewhere."""

    __slots__ = ("face", "tablet")

    def __init__(self, tablet: Rect, face: Rect) -> None:
        self.tablet = tablet
        self.face = face

    def __call__(self, point: tuple[float, float] | None) -> Aoi:
        """The AOI of a plane point; ``None`` (no intersection with the plane) is elsewhere."""
        if point is None:
            return Aoi.ELSEWHERE
        x, y = point
        if self.tablet.contains(x, y):
            return Aoi.TABLET
        if self.face.contains(x, y):
            return Aoi.FACE
        return Aoi.ELSEWHERE

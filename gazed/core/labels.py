"""A frame's gaze to a labelled sample: signs, smoothing, projection, AOI (algorithm.md, 1, 3-5)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from gazed.core.adaptive import AnchorKind, OffsetCalibrator
from gazed.core.aoi import Aoi, AoiMap
from gazed.core.geometry import PlaneProjector, Vec3, gaze_direction
from gazed.core.smoothing import GazeSmoother


def larger_spread(yaw_spread_deg: float | None, pitch_spread_deg: float | None) -> float | None:
    """The larger of a frame's two spreads, the one ``gaze.max_spread_deg`` gates on (None
    when neither is known): one rule for the live estimate and a recorded frame."""
    spreads = [s for s in (yaw_spread_deg, pitch_spread_deg) if s is not None]
    return max(spreads) if spreads else None


class GazeReading(Protocol):
    """One frame's gaze as an estimator gives it (``gazed.vision.estimator.GazeEstimate``)."""

    @property
    def yaw_deg(self) -> float | None:
        """Raw model yaw, degrees; None without gaze."""

    @property
    def pitch_deg(self) -> float | None:
        """Raw model pitch, degrees; None without gaze."""

    @property
    def eye_m(self) -> Vec3 | None:
        """The eyes in the camera frame, metres, when the estimator places them."""

    @property
    def spread_deg(self) -> float | None:
        """The larger of the two heads' spreads, degrees; None when unknown."""


@dataclass(frozen=True, slots=True)
class LabelledSample:
    """A frame after the per-frame core: its smoothed gaze, plane point and AOI."""

    t_us: int
    """Capture time, integer microseconds on the frame clock."""
    yaw_deg: float | None
    """Smoothed yaw after ``gaze.yaw_sign``, degrees; None without gaze."""
    pitch_deg: float | None
    """Smoothed pitch after ``gaze.pitch_sign``, degrees; None without gaze."""
    x_m: float | None
    """Plane point, metres; None without gaze or without an intersection."""
    y_m: float | None
    """Plane point, metres; None without gaze or without an intersection."""
    aoi: Aoi
    """``tablet``, ``face``, ``elsewhere``, or ``none`` without gaze."""

    def fields(self) -> dict[str, Any]:
        """Its gaze as recordings carry it: ``yaw``, ``pitch``, ``x``, ``y``, ``aoi`` (the
        gaze event's first fields, built by ``gazed.service.bus.payloads.gaze``)."""
        return {
            "yaw": self.yaw_deg,
            "pitch": self.pitch_deg,
            "x": self.x_m,
            "y": self.y_m,
            "aoi": self.aoi.value,
        }


class GazeMapper:
    """Turns raw model angles into labelled samples; smoothing state lives across pages.

    With a ``calibrator`` (``detector.kind = "adaptive"``) every gaze sample is corrected by
    the participant's offset in force before it is smoothed (algorithm.md, 11)."""

    __slots__ = (
        "_aois",
        "_calibrator",
        "_eye_m",
        "_max_spread",
        "_pitch_sign",
        "_project",
        "_smooth",
        "_yaw_sign",
    )

    def __init__(
        self,
        *,
        smoother: GazeSmoother,
        projector: PlaneProjector,
        aois: AoiMap,
        eye_m: Vec3 | None,
        yaw_sign: int = 1,
        pitch_sign: int = 1,
        max_spread_deg: float = 0.0,
        calibrator: OffsetCalibrator | None = None,
    ) -> None:
        self._smooth = smoother
        self._project = projector
        self._aois = aois
        self._eye_m = eye_m
        self._yaw_sign = yaw_sign
        self._pitch_sign = pitch_sign
        self._max_spread = max_spread_deg
        self._calibrator = calibrator

    @property
    def calibrator(self) -> OffsetCalibrator | None:
        """The adaptive detector's offset estimate, None for the paper's detector."""
        return self._calibrator

    @property
    def needs_eye(self) -> bool:
        """Whether each frame must give the eye position (``geometry.eye = "face"``)."""
        return self._eye_m is None

    def anchor(
        self, kind: AnchorKind, yaw_raw_deg: float, pitch_raw_deg: float, eye_m: Vec3 | None
    ) -> None:
        """An explicit anchor for the calibrator (raw model angles, as a frame has them)."""
        if self._calibrator is None:
            return
        eye = self._eye_m if self._eye_m is not None else eye_m
        if eye is None:
            raise ValueError("geometry.eye = 'face' needs the eye position of every anchor")
        self._calibrator.anchor(
            kind, self._yaw_sign * yaw_raw_deg, self._pitch_sign * pitch_raw_deg, eye
        )

    def label(self, t_us: int, estimate: GazeReading) -> LabelledSample:
        """Label one estimator result (angles, eye position and spread) captured at ``t_us``."""
        return self(t_us, estimate.yaw_deg, estimate.pitch_deg, estimate.eye_m, estimate.spread_deg)

    def __call__(
        self,
        t_us: int,
        yaw_raw_deg: float | None,
        pitch_raw_deg: float | None,
        eye_m: Vec3 | None = None,
        spread_deg: float | None = None,
    ) -> LabelledSample:
        """Label one frame; ``None`` angles mean the frame has no gaze. ``spread_deg`` (the
        larger of the two heads' spreads) meets ``gaze.max_spread_deg``: a frame whose model
        is unsure has no gaze either (algorithm.md 2.3). The gate is here, in the core, so
        that recordings keep the raw angles and a replay can try another threshold."""
        gated = self._max_spread > 0 and spread_deg is not None and spread_deg > self._max_spread
        if yaw_raw_deg is None or pitch_raw_deg is None or gated:
            return LabelledSample(t_us, None, None, None, None, Aoi.NONE)
        eye = self._eye_m if self._eye_m is not None else eye_m
        if eye is None:
            raise ValueError("geometry.eye = 'face' needs the eye position of every frame")
        yaw_deg = self._yaw_sign * yaw_raw_deg
        pitch_deg = self._pitch_sign * pitch_raw_deg
        calibrator = self._calibrator
        if calibrator is not None:
            calibrator.before(t_us)
            calibrator.observe(t_us, yaw_deg, pitch_deg, eye)
            offset_yaw, offset_pitch = calibrator.offset_deg
            yaw_deg -= offset_yaw
            pitch_deg -= offset_pitch
        yaw, pitch = self._smooth(t_us, math.radians(yaw_deg), math.radians(pitch_deg))
        point = self._project(eye, gaze_direction(yaw, pitch))
        x, y = (None, None) if point is None else point
        return LabelledSample(t_us, math.degrees(yaw), math.degrees(pitch), x, y, self._aois(point))

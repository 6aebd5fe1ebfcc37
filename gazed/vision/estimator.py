"""The estimator protocol: one frame in, the participant's raw model angles out.

Implementations live in their own modules and are imported by name (``model.estimator``, a
key of :data:`gazed.registry.ESTIMATORS`), lazily, so that onnxruntime (or a GPU build of
it) loads only when chosen.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np
import numpy.typing as npt

from gazed.core.geometry import Vec3
from gazed.core.labels import larger_spread
from gazed.registry import ESTIMATORS, resolve

if TYPE_CHECKING:
    from gazed.config import Config
    from gazed.vision.faces import Face

Image = npt.NDArray[np.uint8]


@dataclass(frozen=True, slots=True)
class GazeEstimate:
    """What the estimator saw in one frame; angles None means the frame has no gaze."""

    yaw_deg: float | None
    """Raw model yaw (L2CS convention, before ``gaze.yaw_sign``), degrees."""
    pitch_deg: float | None
    """Raw model pitch, degrees."""
    yaw_spread_deg: float | None = None
    """Standard deviation of the yaw bin distribution, degrees: the confidence signal."""
    pitch_spread_deg: float | None = None
    """Standard deviation of the pitch bin distribution, degrees."""
    face: Face | None = None
    """The participant's face, None when none was found."""
    eye_m: Vec3 | None = None
    """The eyes in the camera frame, with ``geometry.eye = "face"``."""
    timings_ms: Mapping[str, float] = field(default_factory=dict)
    """Time per stage (face, preprocess, model, postprocess), milliseconds."""

    @property
    def spread_deg(self) -> float | None:
        """The larger of the two spreads, for ``gaze.max_spread_deg``; None when unknown."""
        return larger_spread(self.yaw_spread_deg, self.pitch_spread_deg)


class Estimator(Protocol):
    """Estimates the participant's gaze in a frame; blocking, run it in a worker thread."""

    provider: str
    """What runs the model (an ONNX Runtime provider name, or a description)."""

    def estimate(self, image_bgr: Image, t_capture_s: float) -> GazeEstimate:
        """The primary face's gaze in one BGR frame captured at ``t_capture_s`` (the frame
        clock; a scripted estimator answers from it, a vision model needs only the image)."""
        ...


def estimator_from_config(config: Config) -> Estimator:
    """Import the estimator ``model.estimator`` names (:data:`gazed.registry.ESTIMATORS`)
    and build it from the configuration."""
    factory = resolve(ESTIMATORS, config.model.estimator, "model.estimator")
    estimator: Estimator = factory.from_config(config)
    return estimator


def finite(estimate: GazeEstimate) -> GazeEstimate:
    """The estimate without non-finite numbers (a broken model file, a NaN in an ONNX
    graph): such angles mean no gaze, such spreads or eye positions are unknown."""

    def ok(value: float | None) -> float | None:
        return value if value is not None and math.isfinite(value) else None

    yaw, pitch = ok(estimate.yaw_deg), ok(estimate.pitch_deg)
    eye = estimate.eye_m
    if eye is not None and not all(math.isfinite(v) for v in eye):
        eye = None
    if yaw is None or pitch is None:
        yaw = pitch = None
    clean = (yaw, pitch, ok(estimate.yaw_spread_deg), ok(estimate.pitch_spread_deg), eye)
    original = (
        estimate.yaw_deg,
        estimate.pitch_deg,
        estimate.yaw_spread_deg,
        estimate.pitch_spread_deg,
        estimate.eye_m,
    )
    if clean == original:
        return estimate
    return dataclasses.replace(
        estimate,
        yaw_deg=yaw,
        pitch_deg=pitch,
        yaw_spread_deg=clean[2],
        pitch_spread_deg=clean[3],
        eye_m=eye,
    )

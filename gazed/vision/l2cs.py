"""The product's estimator: a face detector in front of the L2CS ONNX model (algorithm.md, 2)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import numpy.typing as npt

from gazed.config import CameraConfig, Config
from gazed.vision.estimator import GazeEstimate
from gazed.vision.eye_position import eye_position
from gazed.vision.faces import Face, FaceDetector, PrimaryFace, detector_from_config
from gazed.vision.gaze_model import Angles, GazeModel
from gazed.vision.preprocess import crop

Image = npt.NDArray[np.uint8]


class L2csEstimator:
    """Face detection, primary-face choice, preprocessing, the model, decoding and the
    optional spread gate, for one frame at a time (or several faces in one call)."""

    def __init__(
        self,
        model: GazeModel,
        faces: FaceDetector,
        *,
        camera: CameraConfig | None = None,
    ) -> None:
        self.model = model
        self.faces = faces
        self.provider = model.provider
        self._primary = PrimaryFace()
        self._camera = camera

    @classmethod
    def from_config(cls, config: Config) -> L2csEstimator:
        """The estimator the configuration describes."""
        model = GazeModel.from_config(config.model)
        camera = config.camera if config.geometry.eye == "face" else None
        return cls(
            model,
            detector_from_config(config.face),
            camera=camera,
        )

    def estimate(self, image_bgr: Image, t_capture_s: float | None = None) -> GazeEstimate:
        """The participant's gaze in one frame (the capture time is not needed)."""
        t0 = time.perf_counter()
        face = self.primary_face(image_bgr)
        face_ms = (time.perf_counter() - t0) * 1e3
        if face is None:
            return GazeEstimate(None, None, timings_ms={"face": face_ms})
        estimate = self.gaze_of(image_bgr, face)
        return dataclasses.replace(estimate, timings_ms={"face": face_ms, **estimate.timings_ms})

    def primary_face(self, image_bgr: Image) -> Face | None:
        """The participant's face in this frame (the face stage alone)."""
        height, width = image_bgr.shape[:2]
        return self._primary(self.faces.detect(image_bgr), width, height)

    def gaze_of(self, image_bgr: Image, face: Face) -> GazeEstimate:
        """The gaze of one face of the frame, with the preprocess, model and postprocess
        timings."""
        t0 = time.perf_counter()
        pixels = crop(image_bgr, face.box)
        if pixels is None:
            return GazeEstimate(None, None, face=face)
        tensor = self.model.tensor([pixels])
        t1 = time.perf_counter()
        outputs = self.model.run(tensor)
        t2 = time.perf_counter()
        estimate = self._estimate(self.model.postprocess(outputs), 0, face)
        t3 = time.perf_counter()
        timings = {
            "preprocess": (t1 - t0) * 1e3,
            "model": (t2 - t1) * 1e3,
            "postprocess": (t3 - t2) * 1e3,
        }
        return dataclasses.replace(estimate, timings_ms=timings)

    def _estimate(self, angles: Angles, row: int, face: Face) -> GazeEstimate:
        yaw, pitch = float(angles.yaw_deg[row]), float(angles.pitch_deg[row])
        yaw_spread = float(angles.yaw_spread_deg[row])
        pitch_spread = float(angles.pitch_spread_deg[row])
        eye = None if self._camera is None else eye_position(face, self._camera)
        if self._camera is not None and eye is None:
            # geometry.eye = "face" and no usable eyes: the gaze cannot be placed.
            return GazeEstimate(None, None, yaw_spread, pitch_spread, face, None)
        return GazeEstimate(yaw, pitch, yaw_spread, pitch_spread, face, eye)

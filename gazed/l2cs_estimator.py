"""The product's estimator: a face detector in front of the L2CS ONNX model (algorithm.md, 2)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from gazed.config import CameraConfig, Config
from gazed.estimator import GazeEstimate
from gazed.eye_position import eye_position
from gazed.faces import Face, FaceDetector, PrimaryFace, detector_from_config
from gazed.gaze_model import Angles, GazeModel
from gazed.preprocess import crop, to_tensor

Image = npt.NDArray[np.uint8]


class L2csEstimator:
    """Face detection, primary-face choice, preprocessing, the model, decoding and the
    optional spread gate, for one frame at a time (or several faces in one call)."""

    def __init__(
        self,
        model: GazeModel,
        faces: FaceDetector,
        *,
        max_spread_deg: float = 0.0,
        camera: CameraConfig | None = None,
    ) -> None:
        self.model = model
        self.faces = faces
        self.provider = model.provider
        self._primary = PrimaryFace()
        self._max_spread = max_spread_deg
        self._camera = camera

    @classmethod
    def from_config(cls, config: Config) -> L2csEstimator:
        """The estimator the configuration describes."""
        m = config.model
        model = GazeModel(
            Path(m.path),
            providers=m.providers,
            intra_op_threads=m.intra_op_threads,
            graph_optimization=m.graph_optimization,
            sha256=m.sha256,
        )
        camera = config.camera if config.geometry.eye == "face" else None
        return cls(
            model,
            detector_from_config(config.face),
            max_spread_deg=config.gaze.max_spread_deg,
            camera=camera,
        )

    def estimate(self, image_bgr: Image) -> GazeEstimate:
        """The participant's gaze in one frame."""
        t0 = time.perf_counter()
        height, width = image_bgr.shape[:2]
        face = self._primary(self.faces.detect(image_bgr), width, height)
        t1 = time.perf_counter()
        pixels = None if face is None else crop(image_bgr, face.box)
        if face is None or pixels is None:
            return GazeEstimate(None, None, face=face, timings_ms={"face": (t1 - t0) * 1e3})
        tensor = to_tensor([pixels])
        t2 = time.perf_counter()
        outputs = self.model.run(tensor)
        t3 = time.perf_counter()
        estimate = self._estimate(self.model.postprocess(outputs), 0, face)
        t4 = time.perf_counter()
        timings = {
            "face": (t1 - t0) * 1e3,
            "preprocess": (t2 - t1) * 1e3,
            "model": (t3 - t2) * 1e3,
            "postprocess": (t4 - t3) * 1e3,
        }
        return GazeEstimate(
            estimate.yaw_deg,
            estimate.pitch_deg,
            estimate.yaw_spread_deg,
            estimate.pitch_spread_deg,
            face,
            estimate.eye_m,
            timings,
        )

    def estimate_faces(self, image_bgr: Image, faces: Sequence[Face]) -> list[GazeEstimate]:
        """The gaze of each given face of one frame, in one model call."""
        crops = [crop(image_bgr, f.box) for f in faces]
        usable = [i for i, c in enumerate(crops) if c is not None]
        results = [GazeEstimate(None, None, face=f) for f in faces]
        if usable:
            angles = self.model.angles(to_tensor([crops[i] for i in usable]))  # type: ignore[misc]
            for row, i in enumerate(usable):
                results[i] = self._estimate(angles, row, faces[i])
        return results

    def _estimate(self, angles: Angles, row: int, face: Face) -> GazeEstimate:
        yaw, pitch = float(angles.yaw_deg[row]), float(angles.pitch_deg[row])
        yaw_spread = float(angles.yaw_spread_deg[row])
        pitch_spread = float(angles.pitch_spread_deg[row])
        eye = None if self._camera is None else eye_position(face, self._camera)
        if self._max_spread > 0 and max(yaw_spread, pitch_spread) > self._max_spread:
            # Glasses and glare spread the bins: such a frame has no gaze (algorithm.md 2.3).
            return GazeEstimate(None, None, yaw_spread, pitch_spread, face, eye)
        return GazeEstimate(yaw, pitch, yaw_spread, pitch_spread, face, eye)

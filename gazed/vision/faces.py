"""The face stage (algorithm.md, 2.1): find faces, keep the participant's.

Detectors: YuNet through ``cv2.FaceDetectorYN``, or ``none`` (the whole frame, or the
fixed ``face.roi``, is the face: pre-cropped video, tests). Detection is restricted to
``face.roi`` when one is configured, which keeps the experimenter out of the picture.
:class:`PrimaryFace` picks the participant among the faces, pure and frame by frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import numpy.typing as npt

from gazed.config import FaceConfig
from gazed.errors import FaceError

KEEP_IOU = 0.3
"""The same person is kept while their box overlaps the previous one by at least this."""

Box = tuple[float, float, float, float]
Point = tuple[float, float]
Image = npt.NDArray[np.uint8]


@dataclass(frozen=True, slots=True)
class Face:
    """A detected face in image pixels."""

    box: Box
    """x_min, y_min, x_max, y_max."""
    score: float
    """The detector's confidence, 1.0 for a fixed region."""
    landmarks: tuple[Point, ...] = ()
    """YuNet's five points: right eye, left eye, nose tip, right and left mouth corners
    (the person's right, which is on the image's left); empty without a detector."""

    @property
    def area(self) -> float:
        """The box's area, square pixels."""
        return max(0.0, self.box[2] - self.box[0]) * max(0.0, self.box[3] - self.box[1])

    @property
    def eyes(self) -> tuple[Point, Point] | None:
        """The right and left eye centres, when the detector gives landmarks."""
        return (self.landmarks[0], self.landmarks[1]) if len(self.landmarks) >= 2 else None


class FaceDetector(Protocol):
    """Finds faces in a BGR frame."""

    def detect(self, image_bgr: Image) -> list[Face]:
        """All faces in the frame (within the configured region)."""
        ...


def iou(a: Box, b: Box) -> float:
    """Intersection over union of two boxes."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


class PrimaryFace:
    """The participant's face: the largest box, ties broken by the distance of its centre to
    the image centre; the same person is kept while their box overlaps the previous one by
    IoU >= 0.3. A frame without faces forgets the previous face."""

    __slots__ = ("_previous",)

    def __init__(self) -> None:
        self._previous: Face | None = None

    def __call__(self, faces: Sequence[Face], width: int, height: int) -> Face | None:
        """Choose among the faces of one frame."""
        previous = self._previous
        chosen: Face | None = None
        if previous is not None and faces:
            overlap, best = max(((iou(f.box, previous.box), f) for f in faces), key=lambda x: x[0])
            if overlap >= KEEP_IOU:
                chosen = best
        if chosen is None and faces:
            cx, cy = width / 2, height / 2

            def rank(face: Face) -> tuple[float, float]:
                fx, fy = (face.box[0] + face.box[2]) / 2, (face.box[1] + face.box[3]) / 2
                return (-face.area, (fx - cx) ** 2 + (fy - cy) ** 2)

            chosen = min(faces, key=rank)
        self._previous = chosen
        return chosen


class WholeFrame:
    """``face.detector = "none"``: the frame, or the fixed region, is the face."""

    def __init__(self, roi: tuple[float, ...] = ()) -> None:
        self._roi = roi

    def detect(self, image_bgr: Image) -> list[Face]:
        """One face: the region clipped to the frame."""
        height, width = image_bgr.shape[:2]
        if self._roi:
            x0, y0, x1, y1 = self._roi
            box = (x0, y0, min(x1, width), min(y1, height))
        else:
            box = (0.0, 0.0, float(width), float(height))
        return [Face(box, 1.0)] if box[2] > box[0] and box[3] > box[1] else []


class YunetDetector:
    """YuNet (OpenCV Zoo, 2023mar layout) through ``cv2.FaceDetectorYN``."""

    def __init__(
        self,
        model_path: Path,
        *,
        score_threshold: float = 0.6,
        nms_threshold: float = 0.3,
        roi: tuple[float, ...] = (),
        scale: float = 1.0,
    ) -> None:
        if not model_path.is_file():
            raise FaceError(
                f"face.model_path = {str(model_path)!r}: no such file; get YuNet with "
                "`gazed models fetch` (face_detection_yunet_2023mar.onnx from the OpenCV Zoo), "
                'or set face.detector = "none"'
            )
        # OpenCV 5 warns on stderr that its new graph engine ignores targets: not ours.
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        try:
            self._detector = cv2.FaceDetectorYN.create(
                str(model_path), "", (320, 320), score_threshold, nms_threshold, 50
            )
        except cv2.error as why:
            raise FaceError(
                f"face.model_path = {str(model_path)!r}: not a YuNet model OpenCV can load "
                f"({str(why).strip().splitlines()[-1]})"
            ) from None
        self._roi = roi
        self._scale = scale
        self._size: tuple[int, int] | None = None

    def detect(self, image_bgr: Image) -> list[Face]:
        """The faces YuNet finds, in full-frame pixels."""
        ox, oy = 0, 0
        if self._roi:
            ox, oy = int(self._roi[0]), int(self._roi[1])
            image_bgr = image_bgr[oy : int(self._roi[3]), ox : int(self._roi[2])]
        full_h, full_w = image_bgr.shape[:2]
        if full_w == 0 or full_h == 0:  # a region outside the frame
            return []
        if self._scale != 1.0:
            size = (max(1, round(full_w * self._scale)), max(1, round(full_h * self._scale)))
            image_bgr = np.asarray(
                cv2.resize(image_bgr, size, interpolation=cv2.INTER_AREA), dtype=np.uint8
            )
        height, width = image_bgr.shape[:2]
        if self._size != (width, height):
            self._detector.setInputSize((width, height))
            self._size = (width, height)
        _, rows = self._detector.detect(image_bgr)
        if rows is None:
            return []
        # Back to full-frame pixels, per axis (rounding the size changes the ratio a little).
        sx, sy = full_w / width, full_h / height
        faces = []
        for row in rows:
            x, y, w, h = (
                float(row[0]) * sx,
                float(row[1]) * sy,
                float(row[2]) * sx,
                float(row[3]) * sy,
            )
            points = tuple(
                (float(row[4 + 2 * i]) * sx + ox, float(row[5 + 2 * i]) * sy + oy) for i in range(5)
            )
            faces.append(Face((x + ox, y + oy, x + w + ox, y + h + oy), float(row[14]), points))
        return faces


def detector_from_config(face: FaceConfig) -> FaceDetector:
    """The face detector the configuration names."""
    if face.detector == "none":
        return WholeFrame(face.roi)
    return YunetDetector(
        Path(face.model_path),
        score_threshold=face.score_threshold,
        nms_threshold=face.nms_threshold,
        roi=face.roi,
        scale=face.detect_scale,
    )

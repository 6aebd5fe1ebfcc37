"""The face stage: primary-face choice, the fixed region, YuNet on the shared real video."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from gazed.config import FaceConfig
from gazed.errors import FaceError
from gazed.vision.faces import (
    Face,
    PrimaryFace,
    WholeFrame,
    YunetDetector,
    detector_from_config,
    iou,
)
from tests.support.paths import asset


def face(x0: float, y0: float, x1: float, y1: float) -> Face:
    return Face((x0, y0, x1, y1), 0.9)


def test_iou() -> None:
    assert iou((0, 0, 10, 10), (0, 0, 10, 10)) == 1.0
    assert iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(50 / 150)
    assert iou((0, 0, 10, 10), (10, 0, 20, 10)) == 0.0


def test_the_largest_face_is_the_participant() -> None:
    choose = PrimaryFace()
    small, large = face(0, 0, 50, 50), face(300, 200, 400, 300)
    assert choose([small, large], 640, 480) == large


def test_equal_sizes_go_to_the_face_nearest_the_centre() -> None:
    choose = PrimaryFace()
    edge, centre = face(0, 0, 100, 100), face(270, 190, 370, 290)
    assert choose([edge, centre], 640, 480) == centre


def test_the_same_person_is_kept_while_their_box_overlaps_by_iou_03() -> None:
    choose = PrimaryFace()
    participant = face(100, 100, 200, 200)
    assert choose([participant], 640, 480) == participant
    # A larger face appears (the experimenter leans in): the participant is kept.
    intruder = face(300, 100, 500, 300)
    moved = face(130, 100, 230, 200)  # IoU with the previous box: 70*100 / 13000 = 0.54
    assert choose([intruder, moved], 640, 480) == moved
    drifted = face(186, 100, 286, 200)  # IoU 44*100 / 15600 = 0.28 < 0.3: a new choice
    assert choose([intruder, drifted], 640, 480) == intruder


def test_an_iou_of_exactly_03_keeps_the_participant() -> None:
    choose = PrimaryFace()
    participant = face(0, 0, 10, 10)
    choose([participant], 640, 480)
    kept = face(0, 0, 10, 3)  # IoU 30 / 100 = 0.3
    assert iou(participant.box, kept.box) == pytest.approx(0.3)
    assert choose([face(100, 100, 300, 300), kept], 640, 480) == kept


def test_a_frame_without_faces_forgets_the_participant() -> None:
    choose = PrimaryFace()
    participant, larger = face(100, 100, 200, 200), face(300, 100, 500, 300)
    choose([participant], 640, 480)
    assert choose([], 640, 480) is None
    assert choose([participant, larger], 640, 480) == larger


def test_whole_frame_and_fixed_region() -> None:
    frame = np.zeros((480, 640, 3), np.uint8)
    assert WholeFrame().detect(frame) == [Face((0.0, 0.0, 640.0, 480.0), 1.0)]
    assert WholeFrame((10, 20, 900, 100)).detect(frame)[0].box == (10, 20, 640, 100)
    assert WholeFrame((700, 0, 800, 10)).detect(frame) == []


def test_a_missing_yunet_model_says_how_to_get_it(tmp_path: Path) -> None:
    with pytest.raises(FaceError, match="gazed models fetch"):
        YunetDetector(tmp_path / "absent.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"junk")
    with pytest.raises(FaceError, match="not a YuNet model OpenCV can load"):
        YunetDetector(junk)


def _frames(name: str) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(asset(name)))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    capture.release()
    return frames


def test_yunet_finds_a_face_in_every_frame_and_the_primary_face_is_stable() -> None:
    model = asset("face_detection_yunet.onnx")
    frames = _frames("faces_classroom_640x480.mp4")
    assert len(frames) == 132
    detector = detector_from_config(FaceConfig(model_path=str(model)))
    choose = PrimaryFace()
    previous = None
    switches = 0
    for frame in frames:
        faces = detector.detect(frame)
        assert faces, "a frame without a face"
        primary = choose(faces, frame.shape[1], frame.shape[0])
        assert primary is not None
        assert len(primary.landmarks) == 5
        right_eye, left_eye = primary.eyes  # type: ignore[misc]
        assert right_eye[0] < left_eye[0]  # the person's right eye is on the image's left
        if previous is not None and iou(previous.box, primary.box) < 0.5:
            # The camera pans: a switch only when the previous person left the picture.
            assert max(iou(previous.box, f.box) for f in faces) < 0.3, "the primary face jumped"
            switches += 1
        previous = primary
    assert switches <= 5  # four people leave the picture in this clip


def test_half_scale_detection_maps_back_to_full_frame_pixels() -> None:
    model = asset("face_detection_yunet.onnx")
    frame = _frames("faces_classroom_1280x720.mp4")[0]
    full = YunetDetector(model, scale=1.0).detect(frame)
    half = YunetDetector(model, scale=0.5).detect(frame)
    assert len(half) >= 5
    for small in half:
        best = max(full, key=lambda f: iou(f.box, small.box))
        assert iou(best.box, small.box) > 0.7
        width = best.box[2] - best.box[0]
        # Landmarks lose precision on small faces at half scale (up to a quarter of a
        # 40-pixel face here): geometry.eye = "face" is better served by detect_scale 1.0.
        for (x, y), (bx, by) in zip(small.landmarks, best.landmarks, strict=True):
            assert abs(x - bx) < 0.3 * width
            assert abs(y - by) < 0.3 * width


def test_a_region_outside_the_frame_finds_nothing() -> None:
    model = asset("face_detection_yunet.onnx")
    frame = np.zeros((480, 640, 3), np.uint8)
    assert YunetDetector(model, roi=(700, 500, 800, 600), scale=0.5).detect(frame) == []


def test_yunet_several_faces_and_the_roi_keeps_one_side() -> None:
    model = asset("face_detection_yunet.onnx")
    frame = _frames("faces_classroom_1280x720.mp4")[0]
    everyone = YunetDetector(model).detect(frame)
    assert len(everyone) >= 5
    left = YunetDetector(model, roi=(0, 0, 640, 720)).detect(frame)
    assert 0 < len(left) < len(everyone)
    assert all(f.box[0] >= 0 and (f.box[0] + f.box[2]) / 2 < 640 for f in left)
    # Boxes are in full-frame pixels, whatever the region.
    right = YunetDetector(model, roi=(640, 0, 1280, 720)).detect(frame)
    assert all(f.box[0] >= 600 for f in right)
    for f in right:  # landmarks carry the region's offset too
        assert all(f.box[0] - 5 <= x <= f.box[2] + 5 for x, _ in f.landmarks)

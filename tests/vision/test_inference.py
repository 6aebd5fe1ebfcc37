"""Decoding, preprocessing, the gaze model and the estimator, on models the tests build."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import structlog
from onnx import TensorProto

from gazed.config import CameraConfig, load_config
from gazed.config.builders import gaze_mapper
from gazed.core.aoi import Aoi
from gazed.core.labels import GazeMapper
from gazed.errors import ConfigError, ModelError
from gazed.vision.decoding import BIN_ANGLES_DEG, decode
from gazed.vision.estimator import estimator_from_config
from gazed.vision.eye_position import eye_position
from gazed.vision.faces import Face, WholeFrame
from gazed.vision.gaze_model import GazeModel, choose_providers
from gazed.vision.l2cs import L2csEstimator
from gazed.vision.preprocess import (
    FIRST_SIZE,
    INPUT_SIZE,
    MEAN_RGB,
    STD_RGB,
    Image,
    Tensor,
    crop,
    to_tensor,
)
from tests.support.models import heads, logits, write_decoded_model, write_model


def to_tensor_reference(crop_bgr: Image) -> Tensor:
    """The model input computed plainly in float, step by step as algorithm.md 2.2 says: the
    reference the fast path is checked against."""
    rgb = cv2.cvtColor(crop_bgr, cv2.COLOR_BGR2RGB)
    small = cv2.resize(rgb, (FIRST_SIZE, FIRST_SIZE), interpolation=cv2.INTER_LINEAR)
    large = cv2.resize(small, (INPUT_SIZE, INPUT_SIZE), interpolation=cv2.INTER_LINEAR)
    x = large.astype(np.float32) / 255.0
    x = (x - MEAN_RGB) / STD_RGB
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None], dtype=np.float32)


def test_decode_one_hot_and_uniform() -> None:
    one_hot = np.full((2, 90), -1e4)
    one_hot[0, 60] = one_hot[1, 0] = 0.0
    mean, spread = decode(one_hot)
    assert mean == pytest.approx([60 * 4 - 180, -180])
    assert spread == pytest.approx([0, 0], abs=1e-9)
    mean, spread = decode(np.zeros((1, 90)))
    assert mean == pytest.approx([BIN_ANGLES_DEG.mean()])  # -2 degrees
    assert spread == pytest.approx([BIN_ANGLES_DEG.std()])


def test_decode_rejects_wrong_shapes() -> None:
    with pytest.raises(ValueError, match=r"\[batch, 90\]"):
        decode(np.zeros((1, 89)))


@pytest.mark.parametrize("shape", [(120, 97), (13, 400), (448, 448), (1, 1)])
def test_fast_preprocessing_equals_the_plain_float_one(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    face = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    fast, plain = to_tensor([face]), to_tensor_reference(face)
    assert fast.shape == plain.shape == (1, 3, 448, 448)
    assert fast.dtype == np.float32
    assert np.abs(fast - plain).max() <= 1e-5


def test_preprocessing_is_rgb_and_normalised() -> None:
    blue = np.zeros((10, 10, 3), dtype=np.uint8)
    blue[..., 0] = 255  # BGR: pure blue
    x = to_tensor([blue])[0]
    assert x[2].mean() == pytest.approx((1 - 0.406) / 0.225, abs=1e-5)  # B is channel 2 in RGB
    assert x[0].mean() == pytest.approx((0 - 0.485) / 0.229, abs=1e-5)


def test_crop_truncates_and_clips_like_the_reference_pipeline() -> None:
    image = np.arange(100 * 80 * 3, dtype=np.uint8).reshape(100, 80, 3)
    face = crop(image, (-5.7, 10.9, 30.99, 200.0))
    assert face is not None
    assert face.shape == (90, 30, 3)
    assert np.array_equal(face, image[10:100, 0:30])
    assert crop(image, (50, 50, 50.5, 60)) is None
    assert crop(image, (90, 10, 120, 20)) is None  # entirely right of the image


def _model(tmp_path: Path, **kwargs: object) -> GazeModel:
    return GazeModel(write_model(tmp_path / "m.onnx", **kwargs))  # type: ignore[arg-type]


def test_the_model_decodes_what_the_graph_computes(tmp_path: Path) -> None:
    weights = heads(seed=3)
    model = GazeModel(write_model(tmp_path / "m.onnx", weights))
    assert model.provider == "CPUExecutionProvider"
    assert not model.decoded
    x = np.random.default_rng(0).standard_normal((3, 3, 448, 448)).astype(np.float32)
    got = model.angles(x)
    expected = logits(x, weights)
    for head in ("yaw", "pitch"):
        mean, spread = decode(expected[head])
        assert getattr(got, f"{head}_deg") == pytest.approx(mean, abs=1e-3)
        assert getattr(got, f"{head}_spread_deg") == pytest.approx(spread, abs=1e-3)


def test_a_decoded_variant_is_recognised_by_its_outputs(tmp_path: Path) -> None:
    model = GazeModel(write_decoded_model(tmp_path / "d.onnx"))
    assert model.decoded
    x = np.ones((1, 3, 448, 448), dtype=np.float32)
    got = model.angles(x)
    assert got.yaw_deg == pytest.approx([10.0])
    assert got.pitch_deg == pytest.approx([10.0])
    assert got.yaw_spread_deg == pytest.approx([7.0])
    assert got.pitch_spread_deg == pytest.approx([8.0])


def test_a_fixed_batch_model_serves_several_faces(tmp_path: Path) -> None:
    weights = heads(seed=4)
    model = GazeModel(write_model(tmp_path / "m.onnx", weights, batch=1))
    x = np.random.default_rng(2).standard_normal((3, 3, 448, 448)).astype(np.float32)
    assert model.angles(x).yaw_deg == pytest.approx(decode(logits(x, weights)["yaw"])[0], abs=1e-3)


@pytest.mark.parametrize(
    ("kwargs", "expected"),
    [
        ({"size": 224}, "input 'image' is tensor(float) ['batch', 3, 224, 224]"),
        ({"input_type": TensorProto.DOUBLE}, "input 'image' is tensor(double)"),
        ({"output_names": ("yaw", "roll")}, "outputs are ['roll', 'yaw']"),
        ({"bins": 91}, "output 'yaw' is tensor(float) ['batch', 91]"),
    ],
)
def test_a_wrong_signature_says_what_was_expected(
    tmp_path: Path, kwargs: dict[str, object], expected: str
) -> None:
    with pytest.raises(ModelError) as caught:
        _model(tmp_path, **kwargs)
    assert expected in str(caught.value)
    assert "expected one float32 input [batch, 3, 448, 448]" in str(caught.value)


def test_model_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="no such file; make it with `gazed export-l2cs"):
        GazeModel(tmp_path / "absent.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model at all")
    with pytest.raises(ModelError, match="not a usable ONNX model"):
        GazeModel(junk)
    path = write_model(tmp_path / "m.onnx")
    with pytest.raises(ModelError, match=r"model\.sha256 expects 0000"):
        GazeModel(path, sha256="0" * 64)
    from gazed.checksum import sha256_of

    assert GazeModel(path, sha256=sha256_of(path)).provider == "CPUExecutionProvider"


def test_a_missing_gpu_provider_is_said_clearly() -> None:
    with structlog.testing.capture_logs() as logs:
        chosen = choose_providers(
            ("CUDAExecutionProvider", "CPUExecutionProvider"), ["CPUExecutionProvider"]
        )
    assert chosen == ["CPUExecutionProvider"]
    assert logs[0]["event"] == "GPU provider asked for but not available"
    assert logs[0]["missing"] == ["CUDAExecutionProvider"]
    with pytest.raises(ModelError, match="none is available"):
        choose_providers(("CUDAExecutionProvider",), ["CPUExecutionProvider"])


def test_session_options_from_config(tmp_path: Path) -> None:
    path = write_model(tmp_path / "m.onnx")
    model = GazeModel(path, intra_op_threads=1, graph_optimization="basic")
    assert model.angles(np.zeros((1, 3, 448, 448), dtype=np.float32)).yaw_deg.shape == (1,)
    for spin_us, allowed in ((0, "0"), (250, "1")):
        options = GazeModel(path, spin_wait_us=spin_us)._session.get_session_options()
        assert options.get_session_config_entry("session.intra_op.allow_spinning") == allowed
        if spin_us:
            assert options.get_session_config_entry("session.intra_op.spin_duration_us") == "250"


def _frame(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (480, 640, 3), dtype=np.uint8)


def test_the_estimator_on_the_whole_frame(tmp_path: Path) -> None:
    weights = heads(seed=5)
    config = load_config(
        overrides=[f"model.path={write_model(tmp_path / 'm.onnx', weights)}", "face.detector=none"]
    )
    estimator = estimator_from_config(config)
    frame = _frame()
    got = estimator.estimate(frame, 0.0)
    expected = logits(to_tensor_reference(frame), weights)
    assert got.yaw_deg == pytest.approx(float(decode(expected["yaw"])[0][0]), abs=1e-3)
    assert got.pitch_deg == pytest.approx(float(decode(expected["pitch"])[0][0]), abs=1e-3)
    assert got.face is not None
    assert got.face.box == (0.0, 0.0, 640.0, 480.0)
    assert set(got.timings_ms) == {"face", "preprocess", "model", "postprocess"}
    assert estimator.provider == "CPUExecutionProvider"


def _gate(max_spread_deg: float) -> GazeMapper:
    return gaze_mapper(load_config(overrides=[f"gaze.max_spread_deg={max_spread_deg}"]))


def test_the_spread_gate_turns_a_flat_frame_into_no_gaze(tmp_path: Path) -> None:
    flat = {name: (np.zeros((3, 90), np.float32), np.zeros(90, np.float32)) for name in ("y", "p")}
    model = GazeModel(write_model(tmp_path / "m.onnx", flat))
    estimate = L2csEstimator(model, WholeFrame()).estimate(_frame())
    # The estimator keeps the raw angles (recordings hold them); the core gates.
    assert estimate.yaw_deg == pytest.approx(-2.0)
    assert estimate.yaw_spread_deg == pytest.approx(float(BIN_ANGLES_DEG.std()))
    args = (0, estimate.yaw_deg, estimate.pitch_deg, None, estimate.spread_deg)
    assert _gate(50.0)(*args).aoi is Aoi.NONE
    assert _gate(0.0)(*args).aoi is not Aoi.NONE


def test_the_gaze_of_each_face(tmp_path: Path) -> None:
    weights = heads(seed=6)
    estimator = L2csEstimator(GazeModel(write_model(tmp_path / "m.onnx", weights)), WholeFrame())
    frame = _frame(1)
    faces = [
        Face((0, 0, 100, 120), 0.9),
        Face((700, 0, 800, 10), 0.9),
        Face((300, 200, 420, 330), 0.8),
    ]
    results = [estimator.gaze_of(frame, face) for face in faces]
    assert results[1].yaw_deg is None  # outside the frame
    for result, face in zip(results, faces, strict=True):
        pixels = crop(frame, face.box)
        if pixels is None:
            continue
        expected = decode(logits(to_tensor_reference(pixels), weights)["yaw"])[0][0]
        assert result.yaw_deg == pytest.approx(float(expected), abs=1e-3)
        assert result.face == face


def test_a_fixed_roi_is_the_face(tmp_path: Path) -> None:
    config = load_config(
        overrides=[
            f"model.path={write_model(tmp_path / 'm.onnx')}",
            "face.detector=none",
            "face.roi=[100, 50, 700, 300]",
        ]
    )
    got = estimator_from_config(config).estimate(_frame(), 0.0)
    assert got.face is not None
    assert got.face.box == (100.0, 50.0, 640.0, 300.0)


def test_eye_position_from_landmarks() -> None:
    camera = CameraConfig(fx=600.0, fy=600.0, cx=320.0, cy=240.0)
    face = Face((0, 0, 1, 1), 1.0, ((290.0, 200.0), (350.0, 200.0), (0, 0), (0, 0), (0, 0)))
    x, y, z = eye_position(face, camera)  # type: ignore[misc]
    assert z == pytest.approx(600 * 0.063 / 60)  # 0.63 m
    assert x == pytest.approx(0.0)
    assert y == pytest.approx(-40 * z / 600)
    tall = CameraConfig(fx=600.0, fy=450.0, cx=300.0, cy=240.0)
    x, y, z = eye_position(face, tall)  # type: ignore[misc]
    assert (x, y) == pytest.approx((20 * z / 600, -40 * z / 450))
    assert eye_position(Face((0, 0, 1, 1), 1.0), camera) is None
    same = Face((0, 0, 1, 1), 1.0, ((300.0, 200.0), (300.5, 200.0)))
    assert eye_position(same, camera) is None


def test_face_mode_gives_the_eye_position_and_no_gaze_without_eyes(tmp_path: Path) -> None:
    camera = CameraConfig(fx=600.0, fy=500.0, cx=320.0, cy=240.0)
    model = GazeModel(write_model(tmp_path / "m.onnx"))
    estimator = L2csEstimator(model, WholeFrame(), camera=camera)
    with_eyes = Face((0, 0, 640, 480), 1.0, ((290.0, 200.0), (350.0, 200.0)))
    without = Face((0, 0, 640, 480), 1.0)
    seen, blind = (estimator.gaze_of(_frame(), face) for face in (with_eyes, without))
    assert seen.eye_m == pytest.approx((0.0, -40 * 0.63 / 500, 0.63))
    assert seen.yaw_deg is not None
    assert blind.yaw_deg is None  # the gaze cannot be placed without the eyes
    assert blind.yaw_spread_deg is not None


def test_face_mode_needs_a_face_detector() -> None:
    with pytest.raises(ConfigError, match=r'needs face landmarks, which face\.detector = "none"'):
        load_config(overrides=["geometry.eye=face", "face.detector=none"])


def test_the_spread_gate_looks_at_either_head(tmp_path: Path) -> None:
    sharp = np.full(90, -50.0, np.float32)
    sharp[45] = 50.0
    weights = {
        "yaw": (np.zeros((3, 90), np.float32), sharp),
        "pitch": (np.zeros((3, 90), np.float32), np.zeros(90, np.float32)),  # flat
    }
    model = GazeModel(write_model(tmp_path / "m.onnx", weights))
    got = L2csEstimator(model, WholeFrame()).estimate(_frame())
    assert got.yaw_spread_deg == pytest.approx(0.0, abs=1e-3)
    assert got.spread_deg == got.pitch_spread_deg  # the pitch head alone is unsure
    sample = _gate(50.0)(0, got.yaw_deg, got.pitch_deg, None, got.spread_deg)
    assert sample.aoi is Aoi.NONE


def test_a_fixed_batch_other_than_one_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="has a fixed batch of 4"):
        GazeModel(write_model(tmp_path / "m.onnx", batch=4))

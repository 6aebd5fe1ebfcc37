"""MobileGaze's ONNX files beside gazed's L2CS ones: the layout detected or named, the
horizontal head first whatever its name, the crop resized once."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from gazed.config import load_config
from gazed.errors import ModelError
from gazed.vision.decoding import decode
from gazed.vision.gaze_model import GazeModel
from gazed.vision.preprocess import MEAN_RGB, STD_RGB, to_tensor
from tests.support.models import heads, logits, write_model


def published(path: Path, names: tuple[str, str] = ("pitch", "yaw")) -> Path:
    """A model laid out as MobileGaze's published files are: input ``input``, batch 1, the
    horizontal head first and named ``pitch`` (its exporter before February 2026)."""
    return write_model(path, heads(), batch=1, output_names=names, input_name="input")


def test_the_horizontal_head_is_the_first_whatever_its_name(tmp_path: Path) -> None:
    x = np.random.default_rng(3).standard_normal((2, 3, 448, 448)).astype(np.float32)
    expected = {name: decode(value)[0] for name, value in logits(x, heads()).items()}
    for names in (("pitch", "yaw"), ("yaw", "pitch"), ("out0", "out1")):
        model = GazeModel(published(tmp_path / f"{names[0]}.onnx", names))
        assert model.layout == "mobilegaze"
        angles = model.angles(x)  # a batch of 2 through a fixed batch of 1
        np.testing.assert_allclose(angles.yaw_deg, expected["yaw"], atol=1e-4)
        np.testing.assert_allclose(angles.pitch_deg, expected["pitch"], atol=1e-4)
    # Named l2cs, the same file is read by its names: a user's explicit choice wins.
    named = GazeModel(published(tmp_path / "named.onnx"), layout="l2cs")
    assert named.layout == "l2cs"
    np.testing.assert_allclose(named.angles(x).yaw_deg, expected["pitch"], atol=1e-4)


def test_gazeds_own_exports_stay_l2cs(tmp_path: Path) -> None:
    model = GazeModel(write_model(tmp_path / "l2cs.onnx"))
    assert model.layout == "l2cs"
    crop = np.random.default_rng(4).integers(0, 255, (97, 83, 3), dtype=np.uint8)
    np.testing.assert_array_equal(model.tensor([crop]), to_tensor([crop]))


def test_mobilegaze_takes_the_crop_resized_once(tmp_path: Path) -> None:
    model = GazeModel(published(tmp_path / "m.onnx"))
    crop = np.random.default_rng(5).integers(0, 255, (97, 83, 3), dtype=np.uint8)
    # MobileGaze's own preprocessing, step by step: RGB, one bilinear resize, ImageNet.
    rgb = cv2.resize(cv2.cvtColor(crop, cv2.COLOR_BGR2RGB), (448, 448)).astype(np.float32)
    reference = ((rgb / 255.0 - MEAN_RGB) / STD_RGB).transpose(2, 0, 1)[None]
    tensor = model.tensor([crop])
    np.testing.assert_allclose(tensor, reference, atol=1e-5)
    assert not np.allclose(tensor, to_tensor([crop]), atol=1e-3)  # not L2CS's two resizes


def test_the_layout_is_a_config_key(tmp_path: Path) -> None:
    path = published(tmp_path / "m.onnx")
    config = load_config(overrides=[f'model.path="{path}"', 'model.layout="l2cs"'])
    assert GazeModel.from_config(config.model).layout == "l2cs"
    assert GazeModel.from_config(load_config(overrides=[f'model.path="{path}"']).model).layout == (
        "mobilegaze"
    )


def test_a_mobilegaze_file_that_is_not_one_is_one_line(tmp_path: Path) -> None:
    wrong = write_model(tmp_path / "w.onnx", input_name="input", bins=28)
    with pytest.raises(ModelError) as refused:
        GazeModel(wrong)
    assert str(refused.value) == (
        f"{wrong}: a MobileGaze model (model.layout, or an input named 'input') has two "
        "float32 outputs [batch, 90], not 'yaw' tensor(float) ['batch', 28], 'pitch' "
        "tensor(float) ['batch', 28]; set model.layout = \"l2cs\" for an L2CS export"
    )


def test_a_mobilenet_v2_in_the_published_layout_runs_and_quantises_exactly(
    tmp_path: Path,
) -> None:
    """The architecture MobileGaze publishes for CPU-only laptops: its depthwise
    convolutions through gazed's model, and through the int8 kernels bit for bit."""
    pytest.importorskip("torch", reason="the MobileNetV2 is built with torch (the dev extra)")
    import sys

    import onnx

    from gazed.modeltools.int8_kernels import movable, quantized_convs, route_to_gemm
    from tests.support.mobilenet import export_mobilegaze_like
    from tests.support.models import run_model
    from tests.support.paths import REPO

    sys.path.insert(0, str(REPO / "scripts"))
    import quantize_int8

    path = export_mobilegaze_like(tmp_path / "mobilenetv2.onnx")
    model = GazeModel(path)
    assert model.layout == "mobilegaze"
    crops = np.random.default_rng(6).integers(0, 255, (2, 120, 100, 3), dtype=np.uint8)
    tensors = [model.tensor([c]) for c in crops]
    angles = model.angles(np.concatenate(tensors))
    assert np.isfinite(angles.yaw_deg).all()
    assert (angles.yaw_spread_deg < 60).all()  # peaked bins: the check below means something
    quantize_int8.quantize(path, tmp_path / "int8.onnx", tensors, model.input_name)
    int8 = onnx.load(str(tmp_path / "int8.onnx"))
    convs = quantized_convs(int8)
    depthwise = [c for c in convs if any(a.name == "group" and a.i > 1 for a in c.attributes)]
    assert len(depthwise) == 17  # one in each inverted residual
    moved = [c.name for c in convs if movable(int8, c)]
    assert {c.name for c in depthwise} & set(moved)
    x = {"input": tensors[0]}
    routed = route_to_gemm(int8, moved)
    for a, b in zip(run_model(int8, x), run_model(routed, x), strict=True):
        np.testing.assert_array_equal(a, b)

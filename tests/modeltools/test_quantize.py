"""The int8 script, on a model the test builds and the shared face video."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from onnx import numpy_helper

from gazed.modeltools.int8_kernels import on_gemm, quantized_convs
from gazed.vision.gaze_model import GazeModel
from gazed.vision.int8 import SAFE_WEIGHT, Cpu, this_cpu
from gazed.vision.preprocess import to_tensor
from tests.support.models import write_conv_model, write_model
from tests.support.paths import REPO, asset

sys.path.insert(0, str(REPO / "scripts"))
import quantize_int8


def quantize(model: Path, out: Path, calibration: int, held_out: int, *more: str) -> int:
    """The script's exit code for ``model``, on the shared face video, with ``--json``."""
    video, faces = asset("faces_classroom_640x480.mp4"), asset("face_detection_yunet.onnx")
    args = ["--model", str(model), "--video", str(video), "--face-model", str(faces)]
    args += ["--out", str(out), "--calibration", str(calibration), "--held-out", str(held_out)]
    return quantize_int8.main([*args, *more, "--json"])


def test_quantize_makes_a_qdq_int8_model_and_reports_its_deviation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    onnx = pytest.importorskip("onnx")
    model, out = write_model(tmp_path / "fp32.onnx"), tmp_path / "int8.onnx"
    assert quantize(model, out, 8, 4) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["calibration_crops"] == 8
    assert report["held_out_crops"] == 4
    assert 0 <= report["median_diff_deg"] <= report["max_diff_deg"] < 5.0
    ops = {node.op_type for node in onnx.load(str(out)).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    int8_weights = [t for t in onnx.load(str(out)).graph.initializer if t.data_type == 3]
    assert int8_weights  # S8 weights (TensorProto.INT8)
    blank = to_tensor([np.zeros((9, 9, 3), np.uint8)])
    assert GazeModel(out).angles(blank).yaw_deg.shape == (1,)
    # Made for every x86-64 CPU by default, and the file says so.
    assert report["target"] == "any"
    assert GazeModel(out).int8_target == "any"
    weights = [numpy_helper.to_array(t) for t in int8_weights]
    assert max(int(np.abs(w.astype(np.int16)).max()) for w in weights) <= SAFE_WEIGHT
    cpu = this_cpu()
    assert report["int8_path"] == (cpu.int8_path if cpu else "unknown")


def test_target_vnni_is_made_only_where_it_can_be_checked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    model, out = write_model(tmp_path / "fp32.onnx"), tmp_path / "int8.onnx"
    cpu = this_cpu()
    if cpu is not None and cpu.vnni:
        assert quantize(model, out, 4, 2, "--target", "vnni") == 0
        assert GazeModel(out).int8_target == "vnni"
        assert json.loads(capsys.readouterr().out.splitlines()[-1])["target"] == "vnni"
    monkeypatch.setattr(quantize_int8, "this_cpu", lambda: Cpu("AMD EPYC", frozenset({"avx2"})))
    out.unlink(missing_ok=True)
    assert quantize(model, out, 4, 2, "--target", "vnni") == 2
    assert capsys.readouterr().err.splitlines() == [
        "quantize_int8: --target vnni: AMD EPYC has no VNNI, so the file could not be checked "
        "here; make it on the machine that will run it, or use --target any"
    ]
    assert not out.exists()


def test_the_stem_is_rewritten_and_the_kernels_chosen(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    onnx = pytest.importorskip("onnx")
    model, out = write_conv_model(tmp_path / "fp32.onnx"), tmp_path / "int8.onnx"
    assert quantize(model, out, 4, 2) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["stem"] == "space-to-depth"
    assert report["max_diff_deg"] < 5.0
    written = onnx.load(str(out))
    assert "SpaceToDepth" in [node.op_type for node in written.graph.node]
    convs = quantized_convs(written)
    assert len(convs) == report["gemm_convs"] + report["direct_convs"] == 3
    assert sorted(c.name for c in convs if on_gemm(written, c)) == report["moved_to_gemm"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fp32.onnx", "int8.onnx"]


def test_an_output_that_cannot_be_written_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model, out = write_model(tmp_path / "fp32.onnx"), tmp_path / "absent" / "int8.onnx"
    assert quantize(model, out, 2, 1) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"quantize_int8: --out {out}: its folder does not exist"]

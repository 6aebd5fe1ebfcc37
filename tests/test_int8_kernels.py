"""Moving int8 convolutions between ONNX Runtime's kernels, on a model the tests quantise."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import numpy_helper

from gazed.int8_kernels import (
    KernelError,
    choose_gemm,
    on_gemm,
    quantized_convs,
    route_to_gemm,
    single_conv,
)
from tests.conftest import REPO
from tests.models import write_conv_model

sys.path.insert(0, str(REPO / "scripts"))
import quantize_int8

CONVS = ["stem", "wide", "point"]


@pytest.fixture(scope="module")
def qdq(tmp_path_factory: pytest.TempPathFactory) -> onnx.ModelProto:
    folder = tmp_path_factory.mktemp("int8")
    fp32 = write_conv_model(folder / "fp32.onnx")
    rng = np.random.default_rng(1)
    calibration = [rng.standard_normal((1, 3, 448, 448)).astype(np.float32) for _ in range(2)]
    quantize_int8.quantize(fp32, folder / "qdq.onnx", calibration, "image")
    return onnx.load(str(folder / "qdq.onnx"))


def run(model: onnx.ModelProto, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return [np.asarray(out) for out in session.run(None, feeds)]


def images(count: int = 2) -> np.ndarray:
    return np.random.default_rng(7).standard_normal((count, 3, 448, 448)).astype(np.float32)


def test_every_quantised_convolution_is_found_on_the_direct_kernel(
    qdq: onnx.ModelProto,
) -> None:
    convs = quantized_convs(qdq)
    assert [c.name for c in convs] == CONVS
    assert not any(on_gemm(qdq, c) for c in convs)
    assert all(c.bias is not None for c in convs)


def test_moving_convolutions_keeps_every_output_bit_for_bit(qdq: onnx.ModelProto) -> None:
    x = {"image": images()}
    before = run(qdq, x)
    for chosen in (["wide"], CONVS):
        routed = route_to_gemm(qdq, chosen)
        moved = {c.name for c in quantized_convs(routed) if on_gemm(routed, c)}
        assert moved == set(chosen)
        for a, b in zip(before, run(routed, x), strict=True):
            np.testing.assert_array_equal(a, b)
    assert not any(on_gemm(qdq, c) for c in quantized_convs(qdq))  # the input is untouched
    twice = route_to_gemm(route_to_gemm(qdq, ["wide"]), ["wide"])
    assert twice.SerializeToString() == route_to_gemm(qdq, ["wide"]).SerializeToString()


def test_a_convolution_alone_computes_what_it_computes_in_the_model(
    qdq: onnx.ModelProto,
) -> None:
    probe = onnx.ModelProto()
    probe.CopyFrom(qdq)
    convs = {c.name: c for c in quantized_convs(qdq)}
    wanted = [convs["wide"].activation, convs["wide"].output]
    probe.graph.output.extend(
        onnx.helper.make_tensor_value_info(n, onnx.TensorProto.UINT8, None) for n in wanted
    )
    x_nchw, y_nchw = run(probe, {"image": images(1)})[2:]
    x = np.ascontiguousarray(x_nchw.transpose(0, 2, 3, 1))
    hw = (x.shape[1], x.shape[2])
    for gemm in (False, True):
        alone = single_conv(qdq, convs["wide"], hw, gemm=gemm)
        assert alone.graph.node[0].domain == "com.microsoft"
        (y,) = run(alone, {convs["wide"].activation: x})
        np.testing.assert_array_equal(y, y_nchw.transpose(0, 2, 3, 1))


def test_the_faster_kernel_is_chosen_only_beyond_the_noise() -> None:
    timings = {"a": (2.0, 1.0), "b": (1.0, 0.97), "c": (1.0, 1.5), "d": (1.0, 0.94)}
    assert choose_gemm(timings) == {"a", "d"}
    assert choose_gemm(timings, margin=0.0) == {"a", "b", "d"}


def test_what_cannot_be_moved_is_named(qdq: onnx.ModelProto) -> None:
    with pytest.raises(KernelError, match="not quantised convolutions of this model: nope"):
        route_to_gemm(qdq, ["nope"])
    broken = onnx.ModelProto()
    broken.CopyFrom(qdq)
    weight = next(t for t in broken.graph.initializer if t.name == quantized_convs(qdq)[1].weight)
    values = numpy_helper.to_array(weight).copy()
    values[0, 0, 0, 0] = -128
    weight.CopyFrom(numpy_helper.from_array(values, weight.name))
    with pytest.raises(KernelError, match=r"wide: its first channel uses the weight value -128"):
        route_to_gemm(broken, ["wide"])


@pytest.mark.parametrize("mode", ["measure", "direct", "gemm"])
def test_the_script_writes_the_chosen_kernels(
    qdq: onnx.ModelProto, tmp_path: Path, mode: str
) -> None:
    source, out = tmp_path / "qdq.onnx", tmp_path / "int8.onnx"
    onnx.save(qdq, str(source))
    tensors = list(images(2)[:, None])
    report = quantize_int8.choose_kernels(source, out, tensors, mode)
    written = onnx.load(str(out))
    on = {c.name for c in quantized_convs(written) if on_gemm(written, c)}
    assert report["gemm_convs"] == len(on)
    assert report["direct_convs"] == len(CONVS) - len(on)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["int8.onnx", "qdq.onnx"]
    if mode == "measure":
        assert report["conv_kernels"] in {"direct", "measured", "gemm"}
        whole = report["whole_model_ms"]
        assert isinstance(whole, dict)
        assert set(whole) == {"direct", "measured", "gemm"}
    else:
        assert report["conv_kernels"] == mode
        assert len(on) == (len(CONVS) if mode == "gemm" else 0)
    for a, b in zip(run(qdq, {"image": images()}), run(written, {"image": images()}), strict=True):
        np.testing.assert_array_equal(a, b)

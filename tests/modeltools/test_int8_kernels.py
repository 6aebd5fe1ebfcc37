"""Moving int8 convolutions between ONNX Runtime's kernels, on models the tests quantise."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from gazed.errors import KernelError
from gazed.modeltools.int8_kernels import (
    choose_gemm,
    movable,
    on_gemm,
    quantized_convs,
    route_to_gemm,
    single_conv,
)
from gazed.modeltools.int8_marks import mark
from gazed.vision.int8 import SAFE_WEIGHT, this_cpu
from tests.support.models import run_model, write_conv_model
from tests.support.paths import REPO

sys.path.insert(0, str(REPO / "scripts"))
import quantize_int8

CONVS = ["stem", "wide", "point"]


def quantised(fp32: Path, folder: Path, target: str = "any") -> onnx.ModelProto:
    rng = np.random.default_rng(1)
    calibration = [rng.standard_normal((1, 3, 448, 448)).astype(np.float32) for _ in range(2)]
    quantize_int8.quantize(fp32, folder / "qdq.onnx", calibration, "image", target)
    return onnx.load(str(folder / "qdq.onnx"))


@pytest.fixture(scope="module")
def qdq(tmp_path_factory: pytest.TempPathFactory) -> onnx.ModelProto:
    folder = tmp_path_factory.mktemp("int8")
    return quantised(write_conv_model(folder / "fp32.onnx"), folder)


def images(count: int = 2) -> np.ndarray:
    return np.random.default_rng(7).standard_normal((count, 3, 448, 448)).astype(np.float32)


def fused_ops(model: onnx.ModelProto, folder: Path) -> list[str]:
    """The operators ONNX Runtime runs after its graph optimisations."""
    options = ort.SessionOptions()
    options.optimized_model_filepath = str(folder / "optimised.onnx")
    ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
    return [node.op_type for node in onnx.load(str(folder / "optimised.onnx")).graph.node]


def test_every_quantised_convolution_is_found_on_the_direct_kernel(
    qdq: onnx.ModelProto,
) -> None:
    convs = quantized_convs(qdq)
    assert [c.name for c in convs] == CONVS
    assert not any(on_gemm(qdq, c) for c in convs)
    assert all(c.bias is not None for c in convs)


def test_moving_convolutions_keeps_every_output_bit_for_bit(
    qdq: onnx.ModelProto, tmp_path: Path
) -> None:
    x = {"image": images()}
    before = run_model(qdq, x)
    for chosen in (["wide"], CONVS):
        routed = route_to_gemm(qdq, chosen)
        # ONNX Runtime fuses them, so the moved weights do reach the integer kernels.
        assert fused_ops(routed, tmp_path).count("QLinearConv") == len(CONVS)
        moved = {c.name for c in quantized_convs(routed) if on_gemm(routed, c)}
        assert moved == set(chosen)
        for a, b in zip(before, run_model(routed, x), strict=True):
            np.testing.assert_array_equal(a, b)
    assert not any(on_gemm(qdq, c) for c in quantized_convs(qdq))  # the input is untouched
    twice = route_to_gemm(route_to_gemm(qdq, ["wide"]), ["wide"])
    assert twice.SerializeToString() == route_to_gemm(qdq, ["wide"]).SerializeToString()


def test_8_bit_weights_move_bit_for_bit_where_the_cpu_has_vnni(tmp_path: Path) -> None:
    cpu = this_cpu()
    if cpu is None or not cpu.vnni:
        pytest.skip(
            f"{cpu.name if cpu else 'this CPU'} has no VNNI: 8-bit weights (--target vnni) "
            "are not exact here, by design (tests/vision/test_int8.py shows it)"
        )
    eight = quantised(write_conv_model(tmp_path / "fp32.onnx"), tmp_path, "vnni")
    assert max(int(np.abs(w.astype(np.int16)).max()) for w in s8_weights(eight)) > SAFE_WEIGHT
    x = {"image": images()}
    for a, b in zip(run_model(eight, x), run_model(route_to_gemm(eight, CONVS), x), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", CONVS)
def test_a_convolution_alone_computes_what_it_computes_in_the_model(
    qdq: onnx.ModelProto, name: str
) -> None:
    conv = {c.name: c for c in quantized_convs(qdq)}[name]
    values = quantize_int8.tensors_of(qdq, images(1), [conv.activation, conv.output])
    x = np.ascontiguousarray(values[conv.activation].transpose(0, 2, 3, 1))
    for gemm in (False, True):
        alone = single_conv(qdq, conv, (x.shape[1], x.shape[2]), gemm=gemm)
        assert alone.graph.node[0].domain == "com.microsoft"
        (y,) = run_model(alone, {conv.activation: x})
        np.testing.assert_array_equal(y, values[conv.output].transpose(0, 2, 3, 1))


def test_the_faster_kernel_is_chosen_only_beyond_the_noise() -> None:
    timings = {"a": (2.0, 1.0), "b": (1.0, 0.97), "c": (1.0, 1.5), "d": (1.0, 0.94)}
    assert choose_gemm(timings) == {"a", "d"}
    assert choose_gemm(timings, margin=0.0) == {"a", "b", "d"}


def with_weight(qdq: onnx.ModelProto, name: str, value: int, channels: slice) -> onnx.ModelProto:
    changed = onnx.ModelProto()
    changed.CopyFrom(qdq)
    conv = {c.name: c for c in quantized_convs(changed)}[name]
    weight = next(t for t in changed.graph.initializer if t.name == conv.weight)
    values = numpy_helper.to_array(weight).copy()
    values[channels, 0, 0, 0] = value
    weight.CopyFrom(numpy_helper.from_array(values, weight.name))
    return changed


def s8_weights(model: onnx.ModelProto) -> list[np.ndarray]:
    return [numpy_helper.to_array(t) for t in model.graph.initializer if t.data_type == 3]


def test_moved_weights_stay_within_7_bits(qdq: onnx.ModelProto) -> None:
    """Where every x86-64 kernel is exact (gazed/vision/int8.py), before and after a move."""
    for model in (qdq, route_to_gemm(qdq, CONVS)):
        weights = s8_weights(model)
        assert weights
        assert all(int(np.abs(w.astype(np.int16)).max()) <= SAFE_WEIGHT for w in weights)
    assert any(int(w.min()) == -SAFE_WEIGHT for w in s8_weights(qdq))  # the range is used


def test_a_channel_at_the_floor_is_passed_over_and_all_of_them_is_an_error(
    qdq: onnx.ModelProto, tmp_path: Path
) -> None:
    first = with_weight(qdq, "wide", -SAFE_WEIGHT, slice(0, 1))
    routed = route_to_gemm(first, ["wide"])
    x = {"image": images()}
    for a, b in zip(run_model(first, x), run_model(routed, x), strict=True):
        np.testing.assert_array_equal(a, b)
    wide = next(c for c in quantized_convs(routed) if c.name == "wide")
    zero_points = numpy_helper.to_array(
        next(t for t in routed.graph.initializer if t.name == wide.w_zero_point)
    )
    assert zero_points[0] == 0
    assert -1 in zero_points
    every = with_weight(qdq, "wide", -SAFE_WEIGHT, slice(None))
    assert [movable(every, c) for c in quantized_convs(every)] == [True, False, True]
    with pytest.raises(
        KernelError,
        match=r"^wide: every output channel uses the weight value -64, the lowest of its 7-bit "
        r"range, so none can be lowered and it cannot be moved exactly; leave it on the direct "
        r"kernel$",
    ):
        route_to_gemm(every, ["wide"])
    # 8-bit weights (--target vnni) have -128 free, and only that.
    eight = with_weight(qdq, "wide", -127, slice(None))
    assert movable(eight, next(c for c in quantized_convs(eight) if c.name == "wide"))
    full = with_weight(qdq, "wide", -128, slice(None))
    with pytest.raises(
        KernelError,
        match=r"^wide: every output channel uses the weight value -128, the lowest of its 8-bit",
    ):
        route_to_gemm(full, ["wide"])
    # The script moves the others and leaves it where it is.
    onnx.save(every, str(tmp_path / "every.onnx"))
    report = quantize_int8.choose_kernels(
        tmp_path / "every.onnx", tmp_path / "int8.onnx", list(images(1)[:, None]), "gemm"
    )
    assert report["moved_to_gemm"] == ["point", "stem"]
    with pytest.raises(KernelError, match=r"^nope: not among the 3 quantised convolutions"):
        route_to_gemm(qdq, ["nope"])


def test_convolutions_that_share_their_weights_are_left_alone(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    w = numpy_helper.from_array(rng.standard_normal((3, 3, 3, 3)).astype(np.float32), "w")
    nodes = [
        helper.make_node("Conv", ["image", "w"], ["a"], name="first", pads=[1, 1, 1, 1]),
        helper.make_node("Conv", ["a", "w"], ["b"], name="second", pads=[1, 1, 1, 1]),
        helper.make_node("Conv", ["b", "w2"], ["c"], name="own", pads=[1, 1, 1, 1]),
    ]
    w2 = numpy_helper.from_array(rng.standard_normal((3, 3, 3, 3)).astype(np.float32), "w2")
    graph = helper.make_graph(
        nodes,
        "shared",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, 448, 448])],
        [helper.make_tensor_value_info("c", TensorProto.FLOAT, None)],
        [w, w2],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(tmp_path / "shared.onnx"))
    assert [c.name for c in quantized_convs(quantised(tmp_path / "shared.onnx", tmp_path))] == [
        "own"
    ]


@pytest.mark.parametrize("mode", ["measure", "direct", "gemm"])
def test_the_script_writes_the_chosen_kernels(
    qdq: onnx.ModelProto, tmp_path: Path, mode: str
) -> None:
    source, out = tmp_path / "qdq.onnx", tmp_path / "int8.onnx"
    onnx.save(qdq, str(source))
    report = quantize_int8.choose_kernels(source, out, list(images(2)[:, None]), mode)
    moved = report["moved_to_gemm"]
    assert isinstance(moved, list)
    written = onnx.load(str(out))
    expected = route_to_gemm(qdq, moved)
    mark(expected, "any")  # and marked for every x86-64 CPU, the default
    assert written.SerializeToString() == expected.SerializeToString()
    assert report["gemm_convs"] == len(moved)
    assert report["direct_convs"] == len(CONVS) - len(moved)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["int8.onnx", "qdq.onnx"]
    if mode == "measure":
        whole = report["whole_model_ms"]
        assert isinstance(whole, dict)
        assert set(whole) == {"direct", "measured", "gemm"}
        assert report["conv_kernels"] == min(whole, key=whole.__getitem__)
    else:
        assert report["conv_kernels"] == mode
        assert moved == (sorted(CONVS) if mode == "gemm" else [])

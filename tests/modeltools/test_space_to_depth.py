"""The stem rewrite computes what the stride-2 convolution computes, and leaves others alone."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from gazed.modeltools.int8_kernels import quantized_convs
from gazed.modeltools.space_to_depth import rewrite_stem
from tests.support.models import run_model, write_conv_model
from tests.support.paths import REPO

sys.path.insert(0, str(REPO / "scripts"))
import quantize_int8


def run(model: onnx.ModelProto, x: np.ndarray) -> list[np.ndarray]:
    return run_model(model, {model.graph.input[0].name: x})


def one_conv(
    kernel: tuple[int, int],
    pads: list[int],
    size: tuple[int, int] = (32, 32),
    *,
    strides: tuple[int, int] = (2, 2),
    group: int = 1,
    dilations: tuple[int, int] = (1, 1),
    bias: bool = True,
    channels: int = 3,
) -> onnx.ModelProto:
    rng = np.random.default_rng(sum(kernel) + sum(pads))
    w = rng.standard_normal((8, channels // group, *kernel)).astype(np.float32)
    initializers = [numpy_helper.from_array(w, "w")]
    inputs = ["x", "w"]
    if bias:
        initializers.append(numpy_helper.from_array(rng.standard_normal(8).astype(np.float32), "b"))
        inputs.append("b")
    node = helper.make_node(
        "Conv",
        inputs,
        ["y"],
        name="stem",
        kernel_shape=list(kernel),
        strides=list(strides),
        pads=pads,
        group=group,
        dilations=list(dilations),
    )
    graph = helper.make_graph(
        [node],
        "one_conv",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", channels, *size])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)],
        initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model


@pytest.mark.parametrize(
    ("kernel", "pads", "size", "bias"),
    [
        ((7, 7), [3, 3, 3, 3], (32, 32), True),  # ResNet's stem
        ((3, 3), [1, 1, 1, 1], (30, 34), True),
        ((4, 4), [0, 0, 0, 0], (32, 32), True),
        ((5, 3), [2, 1, 2, 1], (30, 32), True),
        ((1, 1), [0, 0, 0, 0], (16, 16), True),
        ((7, 7), [2, 3, 4, 3], (30, 32), True),  # uneven padding
        ((7, 7), [3, 3, 3, 3], (32, 32), False),  # no bias
    ],
)
def test_the_rewrite_gives_the_same_outputs(
    kernel: tuple[int, int], pads: list[int], size: tuple[int, int], bias: bool
) -> None:
    model = one_conv(kernel, pads, size, bias=bias)
    rewritten = rewrite_stem(model)
    assert rewritten is not None
    assert [n.op_type for n in rewritten.graph.node] == ["Pad", "SpaceToDepth", "Conv"]
    conv = rewritten.graph.node[2]
    attrs = {a.name: helper.get_attribute_value(a) for a in conv.attribute}
    assert attrs["strides"] == [1, 1]
    assert attrs["kernel_shape"] == [-(-kernel[0] // 2), -(-kernel[1] // 2)]
    assert "w" not in {i.name for i in rewritten.graph.initializer}  # the old weights go
    assert [n.op_type for n in model.graph.node] == ["Conv"]  # the input is untouched
    x = np.random.default_rng(3).standard_normal((2, 3, *size)).astype(np.float32)
    (before,), (after,) = run(model, x), run(rewritten, x)
    assert before.shape == after.shape
    np.testing.assert_allclose(after, before, rtol=1e-5, atol=1e-5)


def test_the_conv_models_stem_is_rewritten_and_its_outputs_kept(tmp_path: Path) -> None:
    model = onnx.load(str(write_conv_model(tmp_path / "m.onnx")))
    rewritten = rewrite_stem(model)
    assert rewritten is not None
    onnx.checker.check_model(rewritten)
    x = np.random.default_rng(5).standard_normal((1, 3, 448, 448)).astype(np.float32)
    for a, b in zip(run(model, x), run(rewritten, x), strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize(
    "model",
    [
        one_conv((7, 7), [3, 3, 3, 3], strides=(1, 1)),
        one_conv((3, 3), [1, 1, 1, 1], dilations=(2, 2)),
        one_conv((3, 3), [1, 1, 1, 1], channels=4, group=2),
        one_conv((7, 7), [3, 3, 3, 3], size=(31, 32)),  # padded height odd
        one_conv((7, 7), [3, 3, 3, 3], bias=False, strides=(2, 1)),
    ],
    ids=["stride-1", "dilated", "grouped", "odd", "uneven-strides"],
)
def test_other_convolutions_are_left_alone(model: onnx.ModelProto) -> None:
    assert rewrite_stem(model) is None


def test_a_dynamic_size_or_no_stem_is_left_alone() -> None:
    dynamic = one_conv((7, 7), [3, 3, 3, 3])
    dims = dynamic.graph.input[0].type.tensor_type.shape.dim
    dims[2].dim_param, dims[3].dim_param = "h", "w"
    assert rewrite_stem(dynamic) is None
    relu_first = one_conv((7, 7), [3, 3, 3, 3])
    relu_first.graph.node.insert(0, helper.make_node("Relu", ["x"], ["r"]))
    relu_first.graph.node[1].input[0] = "r"
    assert rewrite_stem(relu_first) is None


def test_the_rewritten_stem_quantises_to_the_same_weights(tmp_path: Path) -> None:
    plain = write_conv_model(tmp_path / "plain.onnx")
    rewritten = rewrite_stem(onnx.load(str(plain)))
    assert rewritten is not None
    onnx.save(rewritten, str(tmp_path / "stem.onnx"))
    calibration = [np.random.default_rng(1).standard_normal((1, 3, 448, 448)).astype(np.float32)]
    stems = []
    for name in ("plain", "stem"):
        quantize_int8.quantize(
            tmp_path / f"{name}.onnx", tmp_path / f"{name}8.onnx", calibration, "image"
        )
        model = onnx.load(str(tmp_path / f"{name}8.onnx"))
        conv = quantized_convs(model)[0]
        tensors = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
        stems.append((tensors[conv.w_scale], tensors[conv.weight]))
    (scale, weight), (scale2, weight2) = stems
    np.testing.assert_array_equal(scale, scale2)
    for channel, channel2 in zip(weight, weight2, strict=True):  # the same values, rearranged
        np.testing.assert_array_equal(
            np.sort(channel[channel != 0]), np.sort(channel2[channel2 != 0])
        )

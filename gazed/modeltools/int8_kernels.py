"""Which ONNX Runtime kernel runs each int8 convolution of a static QDQ model.

The CPU provider (onnxruntime >= 1.32) picks each fused ``QLinearConv``'s kernel from its
weights alone; a convolution is moved from the direct kernel to QGEMM, exactly, where a
measurement (``scripts/quantize_int8.py``) finds QGEMM faster. Pure: models in, models out.
models/README.md, "int8 on the CPU: which kernel runs each convolution", says the rest.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from gazed.errors import KernelError
from gazed.vision.int8 import SAFE_WEIGHT

_MS_DOMAIN = "com.microsoft"


@dataclass(frozen=True, slots=True)
class QuantConv:
    """One quantised convolution: the Conv node and the tensors around it."""

    name: str  # the node's name, or its output's when the name is empty or repeated
    activation: str  # the uint8 tensor that feeds its input DequantizeLinear
    output: str  # the uint8 tensor its QuantizeLinear writes
    x_scale: str
    x_zero_point: str
    weight: str  # S8 [out, in, kh, kw]
    w_scale: str
    w_zero_point: str  # S8 [out]
    y_scale: str
    y_zero_point: str
    bias: str | None  # int32 [out]
    attributes: tuple[onnx.AttributeProto, ...]


def quantized_convs(model: onnx.ModelProto) -> list[QuantConv]:
    """Every convolution of ``model`` in the fused QDQ form with per-channel S8 weights.

    Convolutions in any other form (fp32, U8 weights, a shared output or weight) are left
    out: their kernel is not chosen by the weights' zero points, or one of them could not be
    moved alone.
    """
    graph = model.graph
    initializers = {i.name: i for i in graph.initializer}
    producer = {out: node for node in graph.node for out in node.output}
    consumers: dict[str, list[onnx.NodeProto]] = {}
    for node in graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)

    def dequantizer(name: str) -> onnx.NodeProto | None:
        node = producer.get(name)
        return node if node is not None and node.op_type == "DequantizeLinear" else None

    names = Counter(node.name for node in graph.node)
    found = []
    for conv in graph.node:
        if conv.op_type != "Conv" or len(conv.input) < 2:
            continue
        x, w = dequantizer(conv.input[0]), dequantizer(conv.input[1])
        has_bias = len(conv.input) > 2 and bool(conv.input[2])
        b = dequantizer(conv.input[2]) if has_bias else None
        after = consumers.get(conv.output[0], [])
        if x is None or w is None or len(after) != 1 or after[0].op_type != "QuantizeLinear":
            continue
        if len(w.input) < 3 or w.input[0] not in initializers or w.input[2] not in initializers:
            continue
        shared = (w.input[0], w.input[2], conv.input[1])
        if any(len(consumers[name]) != 1 for name in shared):
            continue  # shared with another node: moving one would move the other
        weight, zero_point = initializers[w.input[0]], initializers[w.input[2]]
        if weight.data_type != TensorProto.INT8 or len(weight.dims) != 4:
            continue
        if zero_point.data_type != TensorProto.INT8 or list(zero_point.dims) != [weight.dims[0]]:
            continue
        if len(x.input) < 3 or len(after[0].input) < 3 or (has_bias and b is None):
            continue
        found.append(
            QuantConv(
                name=conv.name if names[conv.name] == 1 and conv.name else conv.output[0],
                activation=x.input[0],
                output=after[0].output[0],
                x_scale=x.input[1],
                x_zero_point=x.input[2],
                weight=w.input[0],
                w_scale=w.input[1],
                w_zero_point=w.input[2],
                y_scale=after[0].input[1],
                y_zero_point=after[0].input[2],
                bias=b.input[0] if b is not None else None,
                attributes=tuple(conv.attribute),
            )
        )
    return found


def on_gemm(model: onnx.ModelProto, conv: QuantConv) -> bool:
    """Whether ``conv`` already runs on the QGEMM kernel (a non-zero weight zero point)."""
    zero_point = numpy_helper.to_array(_initializer(model, conv.w_zero_point))
    return bool(np.any(zero_point != 0))


def movable(model: onnx.ModelProto, conv: QuantConv) -> bool:
    """Whether ``conv`` is on the direct kernel and can be moved exactly (one of its output
    channels can be lowered by one within the range its weights keep)."""
    if on_gemm(model, conv):
        return False
    return bool(_free_channels(numpy_helper.to_array(_initializer(model, conv.weight))))


def route_to_gemm(model: onnx.ModelProto, names: Iterable[str]) -> onnx.ModelProto:
    """A copy of ``model`` whose convolutions ``names`` run on the QGEMM kernel, exactly."""
    wanted = set(names)
    routed = onnx.ModelProto()
    routed.CopyFrom(model)
    convs = {c.name: c for c in quantized_convs(routed)}
    unknown = wanted - convs.keys()
    if unknown:
        known = ", ".join(sorted(convs)[:3]) + (", ..." if len(convs) > 3 else "")
        raise KernelError(
            f"{', '.join(sorted(unknown))}: not among the {len(convs)} quantised convolutions "
            f"of this model ({known or 'none'})"
        )
    for name in sorted(wanted):
        conv = convs[name]
        if on_gemm(routed, conv):
            continue
        weight_proto = _initializer(routed, conv.weight)
        zero_point_proto = _initializer(routed, conv.w_zero_point)
        weight, zero_point = _shifted(name, weight_proto, zero_point_proto)
        weight_proto.CopyFrom(weight)
        zero_point_proto.CopyFrom(zero_point)
    return routed


def single_conv(
    model: onnx.ModelProto, conv: QuantConv, input_hw: tuple[int, int], *, gemm: bool
) -> onnx.ModelProto:
    """``conv`` alone, as the CPU provider runs it inside the model: a channels-last
    ``com.microsoft.QLinearConv`` on an NHWC uint8 input [1, h, w, c]. With ``gemm`` it is
    moved to the QGEMM kernel; without, it keeps the kernel it has in ``model``."""
    inputs = [
        conv.activation,
        conv.x_scale,
        conv.x_zero_point,
        conv.weight,
        conv.w_scale,
        conv.w_zero_point,
        conv.y_scale,
        conv.y_zero_point,
    ] + ([conv.bias] if conv.bias is not None else [])
    initializers = [_initializer(model, name) for name in inputs[1:]]
    weight = initializers[2]
    if gemm and not on_gemm(model, conv):
        initializers[2], initializers[4] = _shifted(conv.name, weight, initializers[4])
    group = next((a.i for a in conv.attributes if a.name == "group"), 1)
    channels = int(weight.dims[1]) * group
    node = helper.make_node(
        "QLinearConv", inputs, [conv.output], domain=_MS_DOMAIN, name=conv.name, channels_last=1
    )
    node.attribute.extend(conv.attributes)
    height, width = input_hw
    graph = helper.make_graph(
        [node],
        "single_conv",
        [
            helper.make_tensor_value_info(
                conv.activation, TensorProto.UINT8, [1, height, width, channels]
            )
        ],
        [helper.make_tensor_value_info(conv.output, TensorProto.UINT8, None)],
        initializers,
    )
    opsets = [o for o in model.opset_import if o.domain not in ("", _MS_DOMAIN)]
    opsets += [helper.make_opsetid("", 17), helper.make_opsetid(_MS_DOMAIN, 1)]
    single = helper.make_model(graph, opset_imports=opsets)
    single.ir_version = model.ir_version
    return single


def choose_gemm(timings: dict[str, tuple[float, float]], margin: float = 0.05) -> set[str]:
    """The convolutions whose QGEMM time (second) beats the direct one (first) by ``margin``.

    The margin keeps a convolution where it is when the two are within the noise.
    """
    return {name for name, (direct, gemm) in timings.items() if gemm < direct * (1 - margin)}


def _shifted(
    name: str, weight: onnx.TensorProto, zero_point: onnx.TensorProto
) -> tuple[onnx.TensorProto, onnx.TensorProto]:
    """The weights and zero points re-encoded for the QGEMM kernel, values unchanged: the
    first channel that can be lowered by one (:func:`_free_channels`) is, and its zero point
    becomes -1, so every ``(w - zero_point) * scale``, and with it every output, stays as it
    was. The lowered weights stay where the kernels are exact (gazed/vision/int8.py)."""
    w = numpy_helper.to_array(weight).copy()
    z = numpy_helper.to_array(zero_point).copy()
    free = _free_channels(w)
    if not free:
        floor = _floor(w)
        bits = 7 if floor == -SAFE_WEIGHT else 8
        raise KernelError(
            f"{name}: every output channel uses the weight value {floor}, the lowest of its "
            f"{bits}-bit range, so none can be lowered and it cannot be moved exactly; "
            "leave it on the direct kernel"
        )
    w[free[0]] -= 1
    z[free[0]] = -1
    return numpy_helper.from_array(w, weight.name), numpy_helper.from_array(z, zero_point.name)


def _floor(weight: np.ndarray) -> int:
    """The lowest value a weight of this tensor may take after it is lowered: -64 where all
    of them fit 7 bits (exact on every x86-64 kernel), and -128 where they do not."""
    return -SAFE_WEIGHT if int(np.abs(weight.astype(np.int16)).max()) <= SAFE_WEIGHT else -128


def _free_channels(weight: np.ndarray) -> list[int]:
    """The output channels of ``weight`` that can be lowered by one without leaving its range."""
    floor = _floor(weight)
    lowest = weight.reshape(weight.shape[0], -1).min(axis=1)
    return [int(c) for c in np.flatnonzero(lowest > floor)]


def _initializer(model: onnx.ModelProto, name: str) -> onnx.TensorProto:
    tensor: onnx.TensorProto
    for tensor in model.graph.initializer:
        if tensor.name == name:
            return tensor
    raise KernelError(f"{name}: a convolution's tensor that is not an initializer of the model")

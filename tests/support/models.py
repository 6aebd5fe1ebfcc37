"""Small ONNX models with the canonical L2CS signature, built with the onnx helper.

Each head is ``mean over the pixels of each channel -> [N, 3] @ W + b -> [N, 90]``, so the
expected logits are easy to compute in numpy for any input.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import onnx
from onnx import TensorProto, helper, numpy_helper

Array = npt.NDArray[np.float32]


def heads(seed: int = 0, scale: float = 3.0) -> dict[str, tuple[Array, Array]]:
    """Weights and biases of the two heads."""
    rng = np.random.default_rng(seed)
    return {
        name: (
            (rng.standard_normal((3, 90)) * scale).astype(np.float32),
            (rng.standard_normal(90) * scale).astype(np.float32),
        )
        for name in ("yaw", "pitch")
    }


def logits(x: Array, weights: dict[str, tuple[Array, Array]]) -> dict[str, Array]:
    """What the model computes, in numpy."""
    pooled = x.mean(axis=(2, 3), dtype=np.float64).astype(np.float32)
    return {name: pooled @ w + b for name, (w, b) in weights.items()}


def write_model(
    path: Path,
    weights: dict[str, tuple[Array, Array]] | None = None,
    *,
    batch: int | str = "batch",
    size: int = 448,
    output_names: tuple[str, str] = ("yaw", "pitch"),
    bins: int = 90,
    input_type: int = TensorProto.FLOAT,
    input_name: str = "image",
) -> Path:
    """A canonical model (or a deliberately wrong one, through the keyword arguments; a
    MobileGaze-like one with ``input_name="input"``)."""
    weights = weights or heads()
    image = helper.make_tensor_value_info(input_name, input_type, [batch, 3, size, size])
    source = input_name
    nodes = []
    if input_type != TensorProto.FLOAT:
        nodes.append(helper.make_node("Cast", [input_name], ["image_f"], to=TensorProto.FLOAT))
        source = "image_f"
    nodes.append(helper.make_node("ReduceMean", [source], ["pooled4"], keepdims=1, axes=[2, 3]))
    nodes.append(helper.make_node("Flatten", ["pooled4"], ["pooled"], axis=1))
    initializers = []
    outputs = []
    for (name, (w90, b90)), out in zip(weights.items(), output_names, strict=True):
        # A model with another number of bins, for the signature checks.
        w = np.pad(w90, ((0, 0), (0, max(bins - 90, 0))))[:, :bins]
        b = np.pad(b90, (0, max(bins - 90, 0)))[:bins]
        initializers += [
            numpy_helper.from_array(w, f"{name}_w"),
            numpy_helper.from_array(b, f"{name}_b"),
        ]
        nodes.append(helper.make_node("Gemm", ["pooled", f"{name}_w", f"{name}_b"], [out]))
        outputs.append(helper.make_tensor_value_info(out, TensorProto.FLOAT, [batch, bins]))
    return _saved(helper.make_graph(nodes, "tiny_l2cs", [image], outputs, initializers), path)


def write_decoded_model(path: Path) -> Path:
    """A decoded-variant model: yaw_deg = 10 * mean of channel 0, spreads constant."""
    image = helper.make_tensor_value_info("image", TensorProto.FLOAT, ["batch", 3, 448, 448])
    names = ("yaw_deg", "pitch_deg", "yaw_spread_deg", "pitch_spread_deg")
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["pooled4"], keepdims=1, axes=[2, 3]),
        helper.make_node("Flatten", ["pooled4"], ["pooled"], axis=1),
    ]
    initializers = [numpy_helper.from_array(np.array([-1], dtype=np.int64), "flat")]
    for i, name in enumerate(names):
        column = np.zeros((3, 1), dtype=np.float32)
        column[i % 3, 0] = 10.0 if i < 2 else 0.0
        bias = np.array([0.0 if i < 2 else 5.0 + i], dtype=np.float32)
        initializers += [
            numpy_helper.from_array(column, f"w{i}"),
            numpy_helper.from_array(bias, f"b{i}"),
        ]
        nodes.append(helper.make_node("Gemm", ["pooled", f"w{i}", f"b{i}"], [f"g{i}"]))
        nodes.append(helper.make_node("Reshape", [f"g{i}", "flat"], [name]))
    outputs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["batch"]) for n in names]
    return _saved(helper.make_graph(nodes, "tiny_decoded", [image], outputs, initializers), path)


def write_conv_model(path: Path, seed: int = 0) -> Path:
    """A canonical model with convolutions (ResNet's stem, a 3x3 and a 1x1, ReLUs and a
    residual add), small enough to quantise in a test."""
    rng = np.random.default_rng(seed)

    def conv(name: str, source: str, shape: tuple[int, int, int, int], **attrs: list[int]) -> None:
        w = (rng.standard_normal(shape) / np.sqrt(np.prod(shape[1:]))).astype(np.float32)
        b = (rng.standard_normal(shape[0]) * 0.1).astype(np.float32)
        initializers.extend(
            [numpy_helper.from_array(w, f"{name}_w"), numpy_helper.from_array(b, f"{name}_b")]
        )
        node = helper.make_node(
            "Conv", [source, f"{name}_w", f"{name}_b"], [f"{name}_pre"], name=name
        )
        node.attribute.extend(helper.make_attribute(k, v) for k, v in attrs.items())
        nodes.append(node)
        nodes.append(helper.make_node("Relu", [f"{name}_pre"], [name]))

    nodes: list[onnx.NodeProto] = []
    initializers: list[onnx.TensorProto] = []
    conv("stem", "image", (16, 3, 7, 7), strides=[2, 2], pads=[3, 3, 3, 3])
    conv("wide", "stem", (32, 16, 3, 3), strides=[2, 2], pads=[1, 1, 1, 1])
    conv("point", "wide", (32, 32, 1, 1))
    nodes.append(helper.make_node("Add", ["wide", "point"], ["sum"]))
    nodes.append(helper.make_node("GlobalAveragePool", ["sum"], ["pooled4"]))
    nodes.append(helper.make_node("Flatten", ["pooled4"], ["pooled"], axis=1))
    outputs = []
    for name in ("yaw", "pitch"):
        w = (rng.standard_normal((32, 90)) * 0.5).astype(np.float32)
        initializers.append(numpy_helper.from_array(w, f"{name}_head"))
        nodes.append(helper.make_node("MatMul", ["pooled", f"{name}_head"], [name]))
        outputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, ["batch", 90]))
    image = helper.make_tensor_value_info("image", TensorProto.FLOAT, ["batch", 3, 448, 448])
    return _saved(helper.make_graph(nodes, "conv_l2cs", [image], outputs, initializers), path)


def marked(path: Path, target: str) -> Path:
    """The model at ``path`` marked as scripts/quantize_int8.py marks an int8 file made for
    ``target`` (gazed/modeltools/int8_marks.py)."""
    from gazed.modeltools.int8_marks import mark

    model = onnx.load(str(path))
    mark(model, target)
    onnx.save(model, str(path))
    return path


def _saved(graph: onnx.GraphProto, path: Path) -> Path:
    """``graph`` as a checked opset-17 model in ``path``."""
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path.write_bytes(model.SerializeToString())
    return path


def run_model(model: onnx.ModelProto, feeds: dict[str, npt.NDArray[Any]]) -> list[Array]:
    """Every output of ``model`` for ``feeds``, on ONNX Runtime's CPU provider."""
    import onnxruntime as ort

    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return [np.asarray(out) for out in session.run(None, feeds)]


# Grey levels of uniform frames and where the brightness model says they look.
TABLET_GREY, ELSEWHERE_GREY, FACE_GREY = 230, 128, 20


def write_brightness_model(path: Path) -> Path:
    """A canonical model whose gaze follows the frame's brightness: a bright frame looks at
    the tablet (pitch -24 deg), a mid-grey one elsewhere (+40 deg), a dark one at the robot's
    face (-8 deg), yaw 0; for the default Pepper geometry and AOIs."""
    w_pitch = np.zeros((3, 90), dtype=np.float32)
    b_pitch = np.full(90, -100.0, dtype=np.float32)
    tablet, face, elsewhere = 39, 43, 55  # bins: 4 * bin - 180 degrees
    # The red channel's normalised mean is about +1.8, +0.07 and -1.8 for the three greys.
    w_pitch[0, tablet], b_pitch[tablet] = 60.0, 0.0
    w_pitch[0, face], b_pitch[face] = -60.0, 0.0
    b_pitch[elsewhere] = 60.0
    w_yaw = np.zeros((3, 90), dtype=np.float32)
    b_yaw = np.full(90, -100.0, dtype=np.float32)
    b_yaw[45] = 50.0
    return write_model(path, {"yaw": (w_yaw, b_yaw), "pitch": (w_pitch, b_pitch)})


def grey_frames(level: int, count: int = 2) -> list[npt.NDArray[np.uint8]]:
    """Uniform 640x480 BGR frames of one grey level."""
    return [np.full((480, 640, 3), level, dtype=np.uint8) for _ in range(count)]

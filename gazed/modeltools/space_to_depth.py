"""The stem convolution rewritten as a space-to-depth and a stride-1 convolution.

ResNet's 7x7 stride-2 stem on 3 channels is the slowest int8 layer on ONNX Runtime's CPU
kernels; over the padded input cut into 2x2 blocks (``SpaceToDepth``, 12 channels) it is a
ceil(kh/2) x ceil(kw/2) stride-1 convolution, the same in exact arithmetic. Pure: a model
in, a model out. models/README.md, "The stem", has the figures.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import helper, numpy_helper

_BLOCK = 2


def rewrite_stem(model: onnx.ModelProto) -> onnx.ModelProto | None:
    """A copy of ``model`` with the convolution on its input rewritten, or None when there
    is none of the kind: stride 2, no dilation, one group, float weights in the graph, a
    static spatial size that the padding makes even, and opset 11 or later (for ``Pad``)."""
    graph = model.graph
    opset = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), 0)
    if opset < 11:
        return None
    source = graph.input[0]
    initializers = {i.name: i for i in graph.initializer}
    at = next(
        (
            i
            for i, n in enumerate(graph.node)
            if n.op_type == "Conv" and n.input and n.input[0] == source.name
        ),
        None,
    )
    if at is None:
        return None
    conv = graph.node[at]
    if len(conv.input) < 2 or conv.input[1] not in initializers:
        return None
    attrs = {a.name: helper.get_attribute_value(a) for a in conv.attribute}
    weight = numpy_helper.to_array(initializers[conv.input[1]])
    if weight.ndim != 4 or weight.dtype != np.float32:
        return None
    out_channels, channels, kh, kw = weight.shape
    pads = list(attrs.get("pads", [0, 0, 0, 0]))
    dims = [d.dim_value for d in source.type.tensor_type.shape.dim]
    if (
        list(attrs.get("strides", [1, 1])) != [_BLOCK, _BLOCK]
        or any(d != 1 for d in attrs.get("dilations", [1, 1]))
        or attrs.get("group", 1) != 1
        or attrs.get("auto_pad", b"NOTSET") not in (b"NOTSET", "NOTSET")
        or len(dims) != 4
        or dims[1] != channels
        or not dims[2]
        or not dims[3]
        or (dims[2] + pads[0] + pads[2]) % _BLOCK
        or (dims[3] + pads[1] + pads[3]) % _BLOCK
    ):
        return None

    # w2[o, (py * 2 + px) * C + c, a, b] = w[o, c, 2a + py, 2b + px]: SpaceToDepth's order.
    bh, bw = -(-kh // _BLOCK), -(-kw // _BLOCK)
    padded = np.zeros((out_channels, channels, bh * _BLOCK, bw * _BLOCK), np.float32)
    padded[:, :, :kh, :kw] = weight
    rearranged = (
        padded.reshape(out_channels, channels, bh, _BLOCK, bw, _BLOCK)
        .transpose(0, 3, 5, 1, 2, 4)
        .reshape(out_channels, channels * _BLOCK * _BLOCK, bh, bw)
    )

    rewritten = onnx.ModelProto()
    rewritten.CopyFrom(model)
    graph = rewritten.graph
    conv = graph.node[at]
    prefix = f"{conv.name or conv.output[0]}_space_to_depth"
    pad_amounts = np.array([0, 0, pads[0], pads[1], 0, 0, pads[2], pads[3]], np.int64)
    graph.initializer.extend(
        [
            numpy_helper.from_array(rearranged, f"{prefix}_weight"),
            numpy_helper.from_array(pad_amounts, f"{prefix}_pads"),
        ]
    )
    pad = helper.make_node(
        "Pad", [source.name, f"{prefix}_pads"], [f"{prefix}_padded"], name=f"{prefix}_pad"
    )
    blocks = helper.make_node(
        "SpaceToDepth",
        [f"{prefix}_padded"],
        [f"{prefix}_blocks"],
        name=f"{prefix}_blocks",
        blocksize=_BLOCK,
    )
    graph.node.insert(at, pad)
    graph.node.insert(at + 1, blocks)
    old_weight = conv.input[1]
    conv.input[0], conv.input[1] = f"{prefix}_blocks", f"{prefix}_weight"
    del conv.attribute[:]
    conv.attribute.extend(
        [
            helper.make_attribute("kernel_shape", [bh, bw]),
            helper.make_attribute("strides", [1, 1]),
            helper.make_attribute("pads", [0, 0, 0, 0]),
        ]
    )
    _drop_if_unused(graph, old_weight)
    return rewritten


def _drop_if_unused(graph: onnx.GraphProto, name: str) -> None:
    """Remove the initializer ``name`` (the original stem weights) if nothing reads it now;
    subgraphs, graph outputs and inputs count as readers."""

    def reads(g: onnx.GraphProto) -> bool:
        if any(name in node.input for node in g.node):
            return True
        if any(name == v.name for v in [*g.output, *g.input]):
            return True
        return any(
            reads(sub)
            for node in g.node
            for attr in node.attribute
            for sub in [*([attr.g] if attr.HasField("g") else []), *attr.graphs]
        )

    if not reads(graph):
        keep = [i for i in graph.initializer if i.name != name]
        del graph.initializer[:]
        graph.initializer.extend(keep)

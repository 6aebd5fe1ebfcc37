"""Which CPUs an int8 file is exact on, written into its metadata.

``scripts/quantize_int8.py`` marks every file it makes; gazed reads the mark when it loads
the file and refuses one that is not exact on its CPU (gazed/vision/int8.py says why).
"""

from __future__ import annotations

import onnx

from gazed.vision.int8 import metadata


def mark(model: onnx.ModelProto, target: str) -> None:
    """Write ``target`` (and the weights' range, in words) into ``model``'s metadata,
    keeping what else it holds."""
    kept = {p.key: p.value for p in model.metadata_props}
    onnx.helper.set_model_props(model, {**kept, **metadata(target)})

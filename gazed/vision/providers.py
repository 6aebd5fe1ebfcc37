"""Which ONNX Runtime providers run the gaze model, with which options, and how a frame's
tensor reaches the device.

TensorRT keeps its engines in ``trt-cache/`` beside the model (``model.fp16``: built in half
precision); on a device provider the input is bound to one buffer kept between frames. The
README ("Installing", GPU) says the rest, docs/performance.md what was measured where.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import structlog

log = structlog.get_logger("gazed.model")

TENSORRT = "TensorrtExecutionProvider"
CUDA = "CUDAExecutionProvider"
DEVICES = {TENSORRT: "cuda", CUDA: "cuda"}
"""The providers whose input is bound on the device, and the device's name in ONNX Runtime."""
ENGINE_CACHE = "trt-cache"
"""The folder beside the model where TensorRT keeps its engines."""


def engine_cache(model: Path) -> Path | None:
    """TensorRT's cache folder for ``model`` (made, owner-only), or None where it cannot be
    made (a read-only model folder): TensorRT then builds its engine at every start."""
    folder = model.parent / ENGINE_CACHE
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
    except OSError as why:
        log.warning(
            "no TensorRT engine cache: it is built again at every start",
            folder=str(folder),
            error=why.strerror,
        )
        return None
    return folder


def with_options(chosen: list[str], model: Path, *, fp16: bool) -> list[Any]:
    """``chosen`` as ONNX Runtime's ``providers`` argument: each a name, or (name, options)."""
    providers: list[Any] = []
    for name in chosen:
        if name == TENSORRT:
            options = {"device_id": "0", "trt_fp16_enable": "True" if fp16 else "False"}
            cache = engine_cache(model)
            if cache is not None:
                options |= {
                    "trt_engine_cache_enable": "True",
                    "trt_engine_cache_path": str(cache),
                    "trt_timing_cache_enable": "True",
                    "trt_timing_cache_path": str(cache),
                }
            providers.append((name, options))
        elif name == CUDA:
            providers.append((name, {"device_id": "0"}))
        else:
            providers.append(name)
    return providers


class BoundInput:
    """One input buffer on ``device`` ("cuda", or "cpu" in a test), kept between frames,
    and the outputs copied back to the host after each run."""

    def __init__(self, session: Any, input_name: str, outputs: tuple[str, ...], device: str):
        import onnxruntime as ort

        self._ort = ort
        self._session = session
        self._input_name = input_name
        self._outputs = outputs
        self._device = device
        self._buffer: Any = None
        self._binding = session.io_binding()

    def run(self, batch: npt.NDArray[np.float32]) -> list[npt.NDArray[np.float32]]:
        """The outputs for ``batch``, through the bound buffer (made anew when the batch's
        shape changes)."""
        batch = np.ascontiguousarray(batch, dtype=np.float32)
        buffer = self._buffer
        if buffer is None or tuple(buffer.shape()) != batch.shape:
            buffer = self._ort.OrtValue.ortvalue_from_numpy(batch, self._device, 0)
            self._buffer = buffer
            binding = self._binding
            binding.clear_binding_inputs()
            binding.clear_binding_outputs()
            binding.bind_ortvalue_input(self._input_name, buffer)
            for name in self._outputs:
                binding.bind_output(name, "cpu")
        else:
            buffer.update_inplace(batch)
        self._session.run_with_iobinding(self._binding)
        outputs: list[npt.NDArray[np.float32]] = self._binding.copy_outputs_to_cpu()
        return outputs


def bound_input(
    session: Any, provider: str, input_name: str, outputs: tuple[str, ...], *, bind: bool | None
) -> BoundInput | None:
    """The bound input of a device provider (``bind`` None), of any provider (True: the CPU
    provider's buffer is in host memory), or None (False, or where the binding cannot be
    made: the session's plain run is then used)."""
    device = DEVICES.get(provider, "cpu" if bind else None)
    if device is None or bind is False:
        return None
    with contextlib.suppress(Exception):  # onnxruntime's own exception types, unexported
        return BoundInput(session, input_name, outputs, device)
    log.warning("I/O binding unavailable: frames go through the plain run", provider=provider)
    return None

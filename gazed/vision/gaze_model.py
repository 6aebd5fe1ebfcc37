"""The gaze model: an ONNX Runtime session over a file in one of the layouts gazed knows.

``l2cs``: one float32 input [batch, 3, 448, 448], outputs ``yaw`` and ``pitch`` ([batch, 90]
bin logits) or the decoded ``yaw_deg``, ``pitch_deg`` and their spreads; ``mobilegaze``: an
input named ``input`` (what ``model.layout = "auto"`` goes by), two [batch, 90] outputs, the
horizontal first. models/README.md, "The canonical signature", and algorithm.md 12 say more.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import structlog

from gazed.checksum import sha256_of
from gazed.config import SPIN_WAIT_US, ModelConfig
from gazed.errors import ModelError
from gazed.vision.decoding import BINS, decode
from gazed.vision.int8 import check_target, target_of, this_cpu
from gazed.vision.preprocess import FIRST_SIZE, INPUT_SIZE, Image, Tensor, to_tensor
from gazed.vision.providers import bound_input, with_options

log = structlog.get_logger("gazed.model")

LOGIT_OUTPUTS = ("yaw", "pitch")
DECODED_OUTPUTS = ("yaw_deg", "pitch_deg", "yaw_spread_deg", "pitch_spread_deg")
GPU_PROVIDERS = frozenset(
    {
        "TensorrtExecutionProvider",
        "CUDAExecutionProvider",
        "ROCMExecutionProvider",
        "MIGraphXExecutionProvider",
        "DmlExecutionProvider",
        "CoreMLExecutionProvider",
        "OpenVINOExecutionProvider",
    }
)
_LEVELS = {
    "disabled": "ORT_DISABLE_ALL",
    "basic": "ORT_ENABLE_BASIC",
    "extended": "ORT_ENABLE_EXTENDED",
    "all": "ORT_ENABLE_ALL",
}
EXPECTED = (
    "expected one float32 input [batch, 3, 448, 448] and float32 outputs 'yaw' and 'pitch' "
    "[batch, 90] (or 'yaw_deg', 'pitch_deg', 'yaw_spread_deg', 'pitch_spread_deg' [batch]; "
    "or, for model.layout = 'mobilegaze', two outputs [batch, 90], horizontal first)"
)
MOBILEGAZE_INPUT = "input"
"""What MobileGaze's exporter names the input (gazed's own exports name it ``image``)."""
FIRST_RESIZE = {"l2cs": FIRST_SIZE, "mobilegaze": None}
"""Each layout's first resize of the crop (algorithm.md 2.2 and 12): L2CS's 224, or none."""

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Angles:
    """Decoded raw model angles for a batch of faces, degrees (model convention)."""

    yaw_deg: FloatArray
    pitch_deg: FloatArray
    yaw_spread_deg: FloatArray
    pitch_spread_deg: FloatArray


def choose_providers(requested: tuple[str, ...], available: list[str]) -> list[str]:
    """The requested providers that this onnxruntime has, in the requested order."""
    chosen = [p for p in requested if p in available]
    missing_gpu = [p for p in requested if p in GPU_PROVIDERS and p not in available]
    if missing_gpu:
        log.warning(
            "GPU provider asked for but not available",
            missing=missing_gpu,
            available=available,
            hint="pip uninstall -y onnxruntime && pip install onnxruntime-gpu",
        )
    if not chosen:
        raise ModelError(
            f"model.providers = {list(requested)}: none is available in this onnxruntime; "
            f"available: {available}"
        )
    return chosen


def session_options(
    *,
    intra_op_threads: int = 0,
    spin_wait_us: int = SPIN_WAIT_US,
    graph_optimization: str = "all",
) -> Any:
    """The ``onnxruntime.SessionOptions`` gazed runs a model with (``[model]`` keys)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = intra_op_threads
    # A short spin bridges the gaps between operators; a long one (ONNX Runtime's default)
    # keeps the cores busy after the inference, away from the next frame's face detector.
    options.add_session_config_entry(
        "session.intra_op.allow_spinning", "1" if spin_wait_us else "0"
    )
    if spin_wait_us:
        options.add_session_config_entry("session.intra_op.spin_duration_us", str(spin_wait_us))
    options.graph_optimization_level = getattr(
        ort.GraphOptimizationLevel, _LEVELS[graph_optimization]
    )
    return options


class GazeModel:
    """An opened gaze model; :meth:`angles` runs it on preprocessed face tensors."""

    @classmethod
    def from_config(cls, model: ModelConfig, *, verify: bool = True) -> GazeModel:
        """The model ``[model]`` names, with its settings; ``verify = False`` leaves out
        the sha256 check (for a caller that hashed the file itself)."""
        return cls(
            Path(model.path),
            providers=model.providers,
            intra_op_threads=model.intra_op_threads,
            spin_wait_us=model.spin_wait_us,
            graph_optimization=model.graph_optimization,
            sha256=model.sha256 if verify else "",
            layout=model.layout,
            fp16=model.fp16,
        )

    def __init__(
        self,
        path: Path,
        *,
        providers: tuple[str, ...] = ("CPUExecutionProvider",),
        intra_op_threads: int = 0,
        spin_wait_us: int = SPIN_WAIT_US,
        graph_optimization: str = "all",
        sha256: str = "",
        layout: str = "auto",
        fp16: bool = False,
        bind: bool | None = None,
    ) -> None:
        """``fp16``: TensorRT builds its engine in half precision; ``bind``: the input is
        bound to a buffer kept between frames (None: on the device providers only,
        gazed/vision/providers.py)."""
        # Imported when a model is opened, not with the module: whichever build provides
        # ``onnxruntime`` (the CPU one, or onnxruntime-gpu in its place) loads only then.
        import onnxruntime as ort

        if not path.is_file():
            raise ModelError(
                f"model.path = {str(path)!r}: no such file; make it with `gazed export-l2cs "
                f"L2CSNet_gaze360.pkl {shlex.quote(str(path))}` (models/README.md says where "
                "the weights are)"
            )
        if sha256:
            actual = sha256_of(path)
            if actual != sha256:
                raise ModelError(
                    f"model.path = {str(path)!r}: sha256 is {actual}, model.sha256 expects {sha256}"
                )
        options = session_options(
            intra_op_threads=intra_op_threads,
            spin_wait_us=spin_wait_us,
            graph_optimization=graph_optimization,
        )
        chosen = choose_providers(providers, ort.get_available_providers())
        try:
            self._session = ort.InferenceSession(
                str(path), options, providers=with_options(chosen, path, fp16=fp16)
            )
        except Exception as why:  # onnxruntime raises its own exception types, unexported
            first = str(why).strip().splitlines()[0] if str(why).strip() else type(why).__name__
            raise ModelError(
                f"model.path = {str(path)!r}: not a usable ONNX model: {first}"
            ) from None
        self.path = path
        self.provider: str = self._session.get_providers()[0]
        if self.provider != chosen[0]:
            # onnxruntime falls back silently when a listed provider fails to start.
            log.warning("provider fell back", wanted=chosen[0], using=self.provider)
        signature = _check_signature(self._session, path, layout)
        self.layout = signature.layout
        self.decoded = signature.decoded
        self.input_name = signature.input_name
        self._outputs = signature.outputs
        self._fixed_batch = signature.fixed_batch
        self._bound = bound_input(
            self._session, self.provider, self.input_name, self._outputs, bind=bind
        )
        meta = self._session.get_modelmeta()
        self.int8_target: str | None = target_of(meta.custom_metadata_map, meta.producer_name)
        """Which CPUs this int8 file is exact on (gazed/vision/int8.py); None for fp32."""
        # Whatever the first provider, nodes it lacks run on the CPU provider's kernels.
        check_target(path, self.int8_target, this_cpu())
        log.info(
            "gaze model loaded",
            path=str(path),
            provider=self.provider,
            layout=self.layout,
            decoded=self.decoded,
            int8_target=self.int8_target,
        )

    def tensor(self, crops_bgr: list[Image]) -> Tensor:
        """The input of this model's layout for BGR face crops (algorithm.md 2.2, 12)."""
        return to_tensor(crops_bgr, first_size=FIRST_RESIZE[self.layout])

    def run(self, batch: npt.NDArray[np.float32]) -> list[npt.NDArray[np.float32]]:
        """The model's raw outputs for a [N, 3, 448, 448] batch (logits yaw then pitch, or
        the decoded angles)."""
        names = list(self._outputs)
        if self._bound is not None and (self._fixed_batch != 1 or batch.shape[0] == 1):
            return self._bound.run(batch)
        if self._fixed_batch == 1 and batch.shape[0] != 1:
            parts = [
                self._session.run(names, {self.input_name: batch[i : i + 1]})
                for i in range(len(batch))
            ]
            return [np.concatenate([p[k] for p in parts]) for k in range(len(names))]
        outputs: list[npt.NDArray[np.float32]] = self._session.run(names, {self.input_name: batch})
        return outputs

    def postprocess(self, outputs: list[npt.NDArray[np.float32]]) -> Angles:
        """Angles and spreads from :meth:`run`'s outputs (decoding the logits if needed)."""
        if self.decoded:
            return Angles(*(np.asarray(o, dtype=np.float64).reshape(-1) for o in outputs))
        yaw, yaw_spread = decode(outputs[0])
        pitch, pitch_spread = decode(outputs[1])
        return Angles(yaw, pitch, yaw_spread, pitch_spread)

    def angles(self, batch: npt.NDArray[np.float32]) -> Angles:
        """Yaw, pitch and their spreads for a [N, 3, 448, 448] batch."""
        return self.postprocess(self.run(batch))


@dataclass(frozen=True, slots=True)
class _Signature:
    layout: str
    decoded: bool
    outputs: tuple[str, ...]
    """The outputs to run, yaw first (or the decoded ones in :data:`DECODED_OUTPUTS`' order)."""
    input_name: str
    fixed_batch: int | None


def _check_signature(session: Any, path: Path, layout: str) -> _Signature:
    inputs = session.get_inputs()
    if len(inputs) != 1:
        raise ModelError(f"{path}: has {len(inputs)} inputs; {EXPECTED}")
    image = inputs[0]
    shape = list(image.shape)
    if image.type != "tensor(float)" or len(shape) != 4 or shape[1:] != [3, INPUT_SIZE, INPUT_SIZE]:
        raise ModelError(f"{path}: input {image.name!r} is {image.type} {shape}; {EXPECTED}")
    fixed_batch = shape[0] if isinstance(shape[0], int) else None
    if fixed_batch not in (None, 1):
        raise ModelError(
            f"{path}: input {image.name!r} has a fixed batch of {fixed_batch}; {EXPECTED}"
        )
    outputs = {o.name: o for o in session.get_outputs()}
    if layout == "auto":
        layout = "mobilegaze" if image.name == MOBILEGAZE_INPUT else "l2cs"
        if layout == "mobilegaze":
            log.info(
                "model.layout auto: MobileGaze, by its input's name",
                input=image.name,
                hint='an L2CS export whose input is named "input": set model.layout = "l2cs"',
            )
    if layout == "mobilegaze":
        heads = session.get_outputs()
        if len(heads) != 2 or any(not _logits(o) for o in heads):
            shapes = ", ".join(f"{o.name!r} {o.type} {o.shape}" for o in heads)
            raise ModelError(
                f"{path}: a MobileGaze model (model.layout, or an input named "
                f"{MOBILEGAZE_INPUT!r}) has two float32 outputs [batch, {BINS}], not {shapes}; "
                'set model.layout = "l2cs" for an L2CS export'
            )
        names = (heads[0].name, heads[1].name)  # the horizontal head first, whatever its name
        return _Signature(layout, False, names, image.name, fixed_batch)
    if set(LOGIT_OUTPUTS) <= set(outputs):
        for name in LOGIT_OUTPUTS:
            out = outputs[name]
            if not _logits(out):
                raise ModelError(f"{path}: output {name!r} is {out.type} {out.shape}; {EXPECTED}")
        return _Signature(layout, False, LOGIT_OUTPUTS, image.name, fixed_batch)
    if set(DECODED_OUTPUTS) <= set(outputs):
        for name in DECODED_OUTPUTS:
            out = outputs[name]
            if out.type != "tensor(float)" or len(out.shape) != 1:
                raise ModelError(f"{path}: output {name!r} is {out.type} {out.shape}; {EXPECTED}")
        return _Signature(layout, True, DECODED_OUTPUTS, image.name, fixed_batch)
    raise ModelError(f"{path}: outputs are {sorted(outputs)}; {EXPECTED}")


def _logits(output: Any) -> bool:
    """Whether an output is float32 bin logits, [batch, 90]."""
    shape = output.shape
    return bool(output.type == "tensor(float)" and len(shape) == 2 and shape[1] == BINS)

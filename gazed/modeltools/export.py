"""The official L2CS-Net checkpoint to the canonical ONNX model (``gazed export-l2cs``).

The architecture is rebuilt in plain torch (torch is the ``export`` extra, imported only
by this module), its backbone read off the checkpoint's keys. The file has the signature
of models/README.md, "The canonical signature", and its ``yaw`` is the head
``fc_yaw_gaze``: the horizontal angle (models/README.md, "Which head is yaw").
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gazed.errors import ExportError
from gazed.vision.decoding import BIN_ANGLES_DEG, BINS, decode
from gazed.vision.gaze_model import DECODED_OUTPUTS, LOGIT_OUTPUTS
from gazed.vision.preprocess import INPUT_SIZE

OPSET = 17
LOGIT_TOLERANCE = 1e-4
ANGLE_TOLERANCE_DEG = 0.01
ARCHS: dict[str, tuple[str, tuple[int, int, int, int]]] = {
    "resnet18": ("basic", (2, 2, 2, 2)),
    "resnet34": ("basic", (3, 4, 6, 3)),
    "resnet50": ("bottleneck", (3, 4, 6, 3)),
    "resnet101": ("bottleneck", (3, 4, 23, 3)),
    "resnet152": ("bottleneck", (3, 8, 36, 3)),
}
"""L2CS's own ``getArch``: each backbone's block and blocks per stage (ResNet-50 is the
paper's, and the official weights')."""
ARCH_NAMES = {arch: arch.replace("resnet", "ResNet-") for arch in ARCHS}
DEFAULT_ARCH = "resnet50"


def _torch() -> Any:
    try:
        import torch
    except ImportError:
        raise ExportError(
            "the exporter needs torch: pip install torch==2.13.0 && pip install 'gazed[export]'"
        ) from None
    return torch


def build_l2cs(arch: str = DEFAULT_ARCH, num_bins: int = BINS) -> Any:
    """L2CS-Net on the ResNet backbone ``arch`` (:data:`ARCHS`) with the official module
    names, in plain torch (no torchvision), so that the official state dict loads with
    ``strict=True``."""
    torch = _torch()
    nn = torch.nn
    module: Any = nn.Module
    kind, blocks_per_stage = ARCHS[arch]

    class BasicBlock(module):  # type: ignore[misc]
        expansion = 1

        def __init__(self, inplanes: int, planes: int, stride: int, downsample: Any) -> None:
            super().__init__()
            self.conv1 = nn.Conv2d(
                inplanes, planes, kernel_size=3, stride=stride, padding=1, bias=False
            )
            self.bn1 = nn.BatchNorm2d(planes)
            self.relu = nn.ReLU(inplace=True)
            self.conv2 = nn.Conv2d(planes, planes, kernel_size=3, padding=1, bias=False)
            self.bn2 = nn.BatchNorm2d(planes)
            self.downsample = downsample

        def forward(self, x: Any) -> Any:
            identity = x if self.downsample is None else self.downsample(x)
            out = self.relu(self.bn1(self.conv1(x)))
            out = self.bn2(self.conv2(out))
            return self.relu(out + identity)

    class Bottleneck(module):  # type: ignore[misc]
        expansion = 4

        def __init__(self, inplanes: int, planes: int, stride: int, downsample: Any) -> None:
            super().__init__()
            self.conv1 = nn.Conv2d(inplanes, planes, kernel_size=1, bias=False)
            self.bn1 = nn.BatchNorm2d(planes)
            self.conv2 = nn.Conv2d(
                planes, planes, kernel_size=3, stride=stride, padding=1, bias=False
            )
            self.bn2 = nn.BatchNorm2d(planes)
            self.conv3 = nn.Conv2d(planes, planes * 4, kernel_size=1, bias=False)
            self.bn3 = nn.BatchNorm2d(planes * 4)
            self.relu = nn.ReLU(inplace=True)
            self.downsample = downsample

        def forward(self, x: Any) -> Any:
            identity = x if self.downsample is None else self.downsample(x)
            out = self.relu(self.bn1(self.conv1(x)))
            out = self.relu(self.bn2(self.conv2(out)))
            out = self.bn3(self.conv3(out))
            return self.relu(out + identity)

    block: Any = Bottleneck if kind == "bottleneck" else BasicBlock
    features = 512 * block.expansion

    class L2CS(module):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__()
            self.inplanes = 64
            self.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=2, padding=3, bias=False)
            self.bn1 = nn.BatchNorm2d(64)
            self.relu = nn.ReLU(inplace=True)
            self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
            self.layer1 = self._layer(64, blocks_per_stage[0], 1)
            self.layer2 = self._layer(128, blocks_per_stage[1], 2)
            self.layer3 = self._layer(256, blocks_per_stage[2], 2)
            self.layer4 = self._layer(512, blocks_per_stage[3], 2)
            self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
            self.fc_yaw_gaze = nn.Linear(features, num_bins)
            self.fc_pitch_gaze = nn.Linear(features, num_bins)
            # Unused by the forward pass, but in the official checkpoint.
            self.fc_finetune = nn.Linear(features + 3, 3)

        def _layer(self, planes: int, blocks: int, stride: int) -> Any:
            downsample = None
            out = planes * block.expansion
            if stride != 1 or self.inplanes != out:
                downsample = nn.Sequential(
                    nn.Conv2d(self.inplanes, out, kernel_size=1, stride=stride, bias=False),
                    nn.BatchNorm2d(out),
                )
            layers = [block(self.inplanes, planes, stride, downsample)]
            self.inplanes = out
            layers += [block(self.inplanes, planes, 1, None) for _ in range(1, blocks)]
            return nn.Sequential(*layers)

        def forward(self, x: Any) -> tuple[Any, Any]:
            x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
            x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
            x = torch.flatten(self.avgpool(x), 1)
            return self.fc_yaw_gaze(x), self.fc_pitch_gaze(x)

    return L2CS()


def arch_of(state: Mapping[str, Any]) -> str:
    """The backbone of an L2CS state dict, from its keys: the block (a ``conv3`` in each
    bottleneck) and the blocks of each stage; ResNet-50 when they match no :data:`ARCHS`,
    so that the checkpoint's errors are told against the paper's architecture."""
    kind = "bottleneck" if "layer1.0.conv3.weight" in state else "basic"
    counts = tuple(
        len({key.split(".")[1] for key in state if key.startswith(f"layer{stage}.")})
        for stage in range(1, 5)
    )
    found = [arch for arch, known in ARCHS.items() if known == (kind, counts)]
    return found[0] if found else DEFAULT_ARCH


def _decoded(model: Any) -> Any:
    torch = _torch()
    angles = torch.tensor(BIN_ANGLES_DEG, dtype=torch.float32)
    module: Any = torch.nn.Module

    class Decoded(module):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__()
            self.model = model
            self.register_buffer("angles", angles)

        def forward(self, x: Any) -> tuple[Any, Any, Any, Any]:
            outputs = []
            for logits in self.model(x):
                p = torch.softmax(logits, dim=1)
                mean = p @ self.angles
                var = p @ (self.angles * self.angles) - mean * mean
                outputs += [mean, torch.sqrt(torch.clamp(var, min=0.0))]
            yaw, yaw_spread, pitch, pitch_spread = outputs
            return yaw, pitch, yaw_spread, pitch_spread

    return Decoded()


def load_checkpoint(path: Path) -> dict[str, Any]:
    """The state dict of an official L2CS checkpoint, checked against its architecture
    (:func:`arch_of`)."""
    torch = _torch()
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ExportError(f"{path}: no such checkpoint file") from None
    except Exception as why:  # torch.load fails on a foreign file with many exception types
        raise ExportError(
            f"{path}: not a torch checkpoint that loads safely ({type(why).__name__}); "
            "expected the official L2CSNet_gaze360.pkl state dict"
        ) from None
    if not isinstance(state, Mapping) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise ExportError(f"{path}: not a state dict (a mapping of names to tensors)")
    if state and all(k.startswith("module.") for k in state):  # saved from DataParallel
        state = {k.removeprefix("module."): v for k, v in state.items()}
    arch = arch_of(state)
    name = ARCH_NAMES[arch]
    expected = build_l2cs(arch).state_dict()
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {', '.join(missing[:3])})")
        if extra:
            parts.append(f"{len(extra)} unexpected (e.g. {', '.join(extra[:3])})")
        raise ExportError(f"{path}: not an L2CS-Net {name} checkpoint: keys {'; '.join(parts)}")
    for key, tensor in expected.items():
        if tuple(state[key].shape) != tuple(tensor.shape):
            raise ExportError(
                f"{path}: {key} has shape {list(state[key].shape)}, "
                f"L2CS-Net {name} with 90 bins needs {list(tensor.shape)}"
            )
        if state[key].is_floating_point() and not bool(torch.isfinite(state[key]).all()):
            raise ExportError(f"{path}: {key} holds nan or inf values")
    return dict(state)


@dataclass(frozen=True, slots=True)
class ExportCheck:
    """How the exported file compared with torch on random inputs."""

    max_logit_diff: float | None
    """Largest logit difference; None for a decoded export, which has no logits."""
    max_angle_diff_deg: float
    """Largest difference of the decoded angles and spreads, degrees."""
    arch: str
    """The backbone the checkpoint holds (:data:`ARCHS`)."""


def export_l2cs(
    checkpoint: Path, out: Path, *, decoded: bool = False, check_batch: int = 2, seed: int = 0
) -> ExportCheck:
    """Export ``checkpoint`` to ``out`` and check the file with ONNX Runtime against torch."""
    torch = _torch()
    state = load_checkpoint(checkpoint)
    arch = arch_of(state)
    model = build_l2cs(arch)
    model.load_state_dict(state, strict=True)
    model.eval()
    module = _decoded(model) if decoded else model
    module.eval()  # export restores each module's mode: the wrapper must not be training
    # The first head, fc_yaw_gaze, is the horizontal angle, so it is the output named yaw
    # (the L2CS naming trap, algorithm.md 1; models/README.md, "Which head is yaw").
    output_names = list(DECODED_OUTPUTS if decoded else LOGIT_OUTPUTS)
    dummy = torch.zeros(1, 3, INPUT_SIZE, INPUT_SIZE)
    if out.is_dir():
        raise ExportError(f"{out}: is a folder; give the ONNX file to write, e.g. {out}/l2cs.onnx")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as why:
        raise ExportError(f"{out}: cannot create its folder: {why.strerror}") from None
    tmp = out.with_name(f".{out.name}.partial")
    try:
        with torch.no_grad(), warnings.catch_warnings():
            # dynamo=False: the dynamo exporter needs onnxscript and does not give opset 17
            # here; the TorchScript exporter gives a clean opset-17 graph and warns that it is
            # the legacy path.
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.onnx.export(
                module,
                (dummy,),
                str(tmp),
                input_names=["image"],
                output_names=output_names,
                dynamic_axes={"image": {0: "batch"}, **{n: {0: "batch"} for n in output_names}},
                opset_version=OPSET,
                do_constant_folding=True,
                dynamo=False,
            )
        result = _check(model, tmp, arch, decoded=decoded, batch=check_batch, seed=seed)
        tmp.replace(out)
    except OSError as why:
        raise ExportError(f"{out}: cannot write the model: {why.strerror}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return result


def _check(
    model: Any, path: Path, arch: str, *, decoded: bool, batch: int, seed: int
) -> ExportCheck:
    import onnxruntime as ort

    torch = _torch()
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((batch, 3, INPUT_SIZE, INPUT_SIZE)).astype(np.float32)
    with torch.no_grad():
        yaw_t, pitch_t = (t.numpy() for t in model(torch.from_numpy(x)))
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    outputs = session.run(None, {"image": x})
    want = [*decode(yaw_t), *decode(pitch_t)]  # yaw, yaw spread, pitch, pitch spread
    if decoded:
        logit_diff = None  # the decoded graph has no logits to compare
        yaw, pitch, yaw_spread, pitch_spread = outputs
        got = [yaw, yaw_spread, pitch, pitch_spread]
    else:
        logit_diff = float(
            max(np.abs(outputs[0] - yaw_t).max(), np.abs(outputs[1] - pitch_t).max())
        )
        got = [*decode(outputs[0]), *decode(outputs[1])]
    angle_diff = float(max(np.abs(g - w).max() for g, w in zip(got, want, strict=True)))
    # Written so that nan fails: nan compares false with everything.
    logits_ok = logit_diff is None or logit_diff <= LOGIT_TOLERANCE
    if not (logits_ok and angle_diff <= ANGLE_TOLERANCE_DEG):
        raise ExportError(
            f"{path}: the export disagrees with torch: logits by {logit_diff} "
            f"(allowed {LOGIT_TOLERANCE:g}), angles by {angle_diff:.4f} deg "
            f"(allowed {ANGLE_TOLERANCE_DEG:g})"
        )
    return ExportCheck(logit_diff, angle_diff, arch)

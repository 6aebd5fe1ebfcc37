"""Whether an int8 gaze model computes exactly on this CPU, and which int8 path the CPU takes.

Without VNNI, ONNX Runtime's x86-64 int8 kernels add pairs of products in saturating 16-bit
sums: exact only with 7-bit weights ([-64, 64]). ``scripts/quantize_int8.py`` writes which
CPUs a file is exact on (:data:`TARGET_KEY`); gazed refuses a ``vnni`` or :data:`UNMARKED`
file on a CPU without VNNI (models/README.md, "int8 that is exact on every x86-64 CPU").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from gazed.errors import ModelError

TARGET_KEY = "gazed.int8.target"
"""The metadata key that names the CPUs an int8 file is exact on (one of :data:`TARGETS`)."""
WEIGHTS_KEY = "gazed.int8.weights"
"""The metadata key that says how the weights were quantised, for a reader of the file."""
TARGET_ANY = "any"
TARGET_VNNI = "vnni"
TARGETS = (TARGET_ANY, TARGET_VNNI)
UNMARKED = "unmarked"
"""The target of an ONNX Runtime int8 file without :data:`TARGET_KEY`: exact only with VNNI."""
QUANTISER = "onnx.quantize"
"""The producer name ONNX Runtime's quantiser writes into the files it makes."""
WEIGHT_LIMIT = {TARGET_ANY: 64, TARGET_VNNI: 127}
"""The largest weight magnitude of each target: 7 bits for ``any``, 8 for ``vnni``."""
SAFE_WEIGHT = WEIGHT_LIMIT[TARGET_ANY]
"""Weights within +-this are exact on every x86-64 int8 kernel (2 * 255 * 64 <= 32767)."""

_VNNI_FLAGS = ("avx512_vnni", "avx_vnni")
CPUINFO = Path("/proc/cpuinfo")


def metadata(target: str) -> dict[str, str]:
    """The metadata ``scripts/quantize_int8.py`` writes into an int8 file made for ``target``."""
    limit = WEIGHT_LIMIT[target]
    return {
        TARGET_KEY: target,
        WEIGHTS_KEY: (
            f"static QDQ: uint8 activations, int8 per-channel symmetric weights in "
            f"[-{limit}, {limit}]; exact on "
            + ("every x86-64 CPU" if target == TARGET_ANY else "CPUs with VNNI or AMX only")
        ),
    }


@dataclass(frozen=True, slots=True)
class Cpu:
    """What gazed needs to know of this CPU: its name and its feature flags."""

    name: str
    flags: frozenset[str]

    @property
    def vnni(self) -> bool:
        """Whether the int8 kernels add products in 32 bits (AVX-512 VNNI or AVX-VNNI)."""
        return any(flag in self.flags for flag in _VNNI_FLAGS)

    @property
    def int8_path(self) -> str:
        """The int8 kernels ONNX Runtime's CPU provider takes on this CPU, in words."""
        if "amx_int8" in self.flags and "avx512_vnni" in self.flags:
            return "AMX (QGEMM) and AVX-512 VNNI (direct convolutions): 32-bit sums"
        if "avx512_vnni" in self.flags:
            return "AVX-512 VNNI: 32-bit sums"
        if "avx_vnni" in self.flags:
            return "AVX-VNNI: 32-bit sums"
        saturating = "16-bit pair sums (exact with 7-bit weights only)"
        if {"avx512bw", "avx512dq", "avx512vl"} <= self.flags:
            return f"AVX-512 without VNNI: {saturating}"
        if "avx2" in self.flags:
            return f"AVX2 without VNNI: {saturating}"
        return "not AVX2 or later, or not x86-64: ONNX Runtime's generic kernels"


def parse_cpuinfo(text: str) -> Cpu | None:
    """The first processor of a Linux ``/proc/cpuinfo``; None when it lists no x86 flags."""
    name, flags = "", None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not name:
            name = value.strip()
        elif key == "flags" and flags is None:
            flags = frozenset(value.split())
        if name and flags is not None:
            break
    return None if flags is None else Cpu(name or "unknown x86-64", flags)


def this_cpu(cpuinfo: Path = CPUINFO) -> Cpu | None:
    """This machine's CPU, or None where its features cannot be read (not Linux x86-64)."""
    try:
        return parse_cpuinfo(cpuinfo.read_text(encoding="utf-8", errors="replace"))
    except OSError:
        return None


def target_of(metadata: Mapping[str, str], producer: str) -> str | None:
    """The int8 target of a model from its metadata and producer; None for a model that no
    int8 quantiser made (fp32)."""
    target = metadata.get(TARGET_KEY)
    if target is None and producer == QUANTISER:
        return UNMARKED
    return target


def check_target(path: Path, target: str | None, cpu: Cpu | None) -> None:
    """Refuse an int8 file (``target`` from :func:`target_of`) that is not exact on ``cpu``,
    whatever the provider: the nodes a GPU provider lacks run on the CPU's kernels."""
    if target is None or target == TARGET_ANY:
        return
    if target not in (*TARGETS, UNMARKED):
        raise ModelError(
            f"model.path = {str(path)!r}: its metadata {TARGET_KEY} = {target!r} is not one "
            f"of {', '.join(TARGETS)}; make the file again with scripts/quantize_int8.py"
        )
    if cpu is not None and cpu.vnni:
        return
    which = "this CPU's features cannot be read" if cpu is None else f"{cpu.name} has no VNNI"
    made = (
        "made with --target vnni"
        if target == TARGET_VNNI
        else f"that does not say which CPUs it is exact on (no {TARGET_KEY}: made before "
        "the targets, or elsewhere)"
    )
    raise ModelError(
        f"model.path = {str(path)!r}: an int8 model {made}, and {which}: "
        "its 16-bit int8 sums can saturate here and give wrong gaze; make the model again "
        "with scripts/quantize_int8.py --target any (exact on every x86-64 CPU), or use "
        "the fp32 model"
    )

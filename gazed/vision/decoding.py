"""From L2CS bin logits to angles and their spread (algorithm.md, 2.3)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

BINS = 90
BIN_WIDTH_DEG = 4.0
OFFSET_DEG = -180.0
# The angle each bin stands for: i * 4 - 180 degrees.
BIN_ANGLES_DEG = np.arange(BINS, dtype=np.float64) * BIN_WIDTH_DEG + OFFSET_DEG

FloatArray = npt.NDArray[np.float64]


def decode(logits: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Softmax over the bins of each row, then the expected angle and the standard
    deviation of the bin distribution, both in degrees; one value per row."""
    z = np.asarray(logits, dtype=np.float64)
    if z.ndim != 2 or z.shape[1] != BINS:
        raise ValueError(f"expected logits of shape [batch, {BINS}], got {list(z.shape)}")
    z = z - z.max(axis=1, keepdims=True)
    p = np.exp(z)
    p /= p.sum(axis=1, keepdims=True)
    mean = p @ BIN_ANGLES_DEG
    spread = np.sqrt(np.maximum(p @ BIN_ANGLES_DEG**2 - mean**2, 0.0))
    return mean, spread

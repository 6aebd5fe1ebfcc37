"""L2CS preprocessing of face crops (algorithm.md, 2.2): the model's canonical input tensor.

Crop the box (clipped to the image, coordinates truncated to integers as the reference
pipeline does), BGR -> RGB, resize to 224x224 and then to 448x448 (bilinear), scale to
[0, 1], normalise with the ImageNet mean and std, NCHW float32. MobileGaze's models take
the crop resized once, to 448x448 (``first_size=None``).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

FIRST_SIZE = 224
INPUT_SIZE = 448
MEAN_RGB = np.array([0.485, 0.456, 0.406], dtype=np.float32)
STD_RGB = np.array([0.229, 0.224, 0.225], dtype=np.float32)

Image = npt.NDArray[np.uint8]
Tensor = npt.NDArray[np.float32]
Box = tuple[float, float, float, float]
_INV_STD = (1.0 / STD_RGB).reshape(1, 3, 1, 1)


def crop(image_bgr: Image, box: Box) -> Image | None:
    """The box's pixels, as the reference pipeline cuts them; None when nothing is left."""
    height, width = image_bgr.shape[:2]
    x0, y0 = max(int(box[0]), 0), max(int(box[1]), 0)
    x1, y1 = min(int(box[2]), width), min(int(box[3]), height)
    if x1 <= x0 or y1 <= y0:
        return None
    return image_bgr[y0:y1, x0:x1]


def to_tensor(crops_bgr: Sequence[Image], first_size: int | None = FIRST_SIZE) -> Tensor:
    """The model input for BGR face crops, [len(crops), 3, 448, 448], through a first
    resize to ``first_size`` (L2CS's 224; None: straight to 448).

    ``cv2.dnn.blobFromImages`` does the (last) resize, bilinear, the channel swap, the mean
    and the scale in one pass (about 5x faster than numpy); only the division by std is left.
    """
    small = (
        list(crops_bgr)
        if first_size is None
        else [
            cv2.resize(c, (first_size, first_size), interpolation=cv2.INTER_LINEAR)
            for c in crops_bgr
        ]
    )
    blob = cv2.dnn.blobFromImages(
        small,
        scalefactor=1.0 / 255.0,
        size=(INPUT_SIZE, INPUT_SIZE),
        # With swapRB the mean is given in the swapped (RGB) order.
        mean=tuple(float(m) * 255.0 for m in MEAN_RGB),
        swapRB=True,
        crop=False,
    )
    return np.ascontiguousarray(np.multiply(blob, _INV_STD), dtype=np.float32)

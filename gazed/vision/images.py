"""Camera frames read back from JPEG files anyone may have made (a recording's ``frames/``).

A decoder allocates what a JPEG's header claims before it reads a pixel, so the header is
read first (:func:`jpeg_size`), and a file too large, or not a JPEG, is never decoded:
:func:`read_jpeg` says why it was skipped (:class:`Skip`), for the caller to count
(docs/security.md, "Recordings and configuration files as untrusted input").
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Any

import cv2
import numpy as np

Image = np.ndarray[Any, np.dtype[np.uint8]]

MAX_PIXELS = 4096 * 4096
"""The most pixels a frame is decoded with: a 4K camera's frames fit (Pepper's are
640x480); a frame this large takes 48 MiB decoded."""
MAX_BYTES = 3 * MAX_PIXELS
"""The largest frame file read: a JPEG larger than its pixels uncompressed is no camera's."""
_SOI = b"\xff\xd8"
_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
"""The start-of-frame markers, which carry the image's size (0xC4, 0xC8 and 0xCC are not)."""
_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})
"""Markers without a length field."""
_SOS = 0xDA
"""Start of scan: the compressed data follows, so the frame header came before or is missing."""


class Skip(StrEnum):
    """Why a frame file was not decoded."""

    TOO_LARGE = "too_large"
    """Over :data:`MAX_PIXELS` pixels, or over :data:`MAX_BYTES` bytes."""
    UNDECODABLE = "undecodable"
    """Not a JPEG, or one the decoder cannot read."""


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` from a JPEG's frame header, None when ``data`` is not a JPEG or
    has no frame header before its scan."""
    if not data.startswith(_SOI):
        return None
    at = len(_SOI)
    while at + 4 <= len(data):
        if data[at] != 0xFF:
            return None
        marker = data[at + 1]
        if marker == 0xFF:  # fill bytes may pad before a marker
            at += 1
            continue
        if marker in _STANDALONE:
            at += 2
            continue
        if marker == _SOS:
            return None
        length = int.from_bytes(data[at + 2 : at + 4], "big")
        if marker in _SOF:
            if length < 7 or at + 9 > len(data):
                return None
            height = int.from_bytes(data[at + 5 : at + 7], "big")
            width = int.from_bytes(data[at + 7 : at + 9], "big")
            return width, height
        if length < 2:
            return None
        at += 2 + length
    return None


def read_jpeg(path: Path) -> Image | Skip:
    """The frame in the JPEG file ``path`` as BGR, or why it was skipped: too large (its
    header's size checked before decoding) or undecodable. An :class:`OSError` reading it
    is the caller's."""
    if path.stat().st_size > MAX_BYTES:
        return Skip.TOO_LARGE
    data = path.read_bytes()
    size = jpeg_size(data)
    if size is None or 0 in size:
        return Skip.UNDECODABLE
    if size[0] * size[1] > MAX_PIXELS:
        return Skip.TOO_LARGE
    # The data was checked to be a JPEG, and imdecode chooses its decoder by the data:
    # what is decoded is the image whose size was checked.
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        return Skip.UNDECODABLE
    return np.asarray(image, dtype=np.uint8)

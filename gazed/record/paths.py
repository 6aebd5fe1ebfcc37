"""File names made from recorded text (a session's name, a participant's id), kept safe.

A recording is a file anyone may have edited: its session name ends up in the names of the
files that ``gazed analyze`` and ``gazed report`` write (and read, for annotations). Every
such name is made by :func:`safe_name` and joined to its folder by :func:`inside`, so that
no recorded text reaches outside the folder the user gave.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

from gazed.errors import OutputError

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")
MAX_NAME = 80
"""The longest name made (file systems allow 255 bytes, and callers add to it)."""
_DIGEST = 10


def safe_name(text: str) -> str:
    """``text`` as one file name: a name of letters, digits, ``.``, ``_`` and ``-`` (not
    starting with ``.`` or ``-``, at most :data:`MAX_NAME` long) is kept as it is; any other
    has every other character replaced by ``_`` and a short digest of ``text`` added, so
    that two different texts never give one name."""
    if _UNSAFE.search(text) is None and 0 < len(text) <= MAX_NAME and text[0] not in ".-":
        return text
    cleaned = _UNSAFE.sub("_", text).lstrip(".-")[: MAX_NAME - _DIGEST - 1]
    digest = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()[:_DIGEST]
    return f"{cleaned}-{digest}" if cleaned else digest


def inside(folder: Path, name: str) -> Path:
    """``folder / name``, refused with one line when it resolves outside ``folder`` (a
    symbolic link already there, or a ``name`` not made by :func:`safe_name`)."""
    path = folder / name
    if not path.resolve().is_relative_to(folder.resolve()):
        raise OutputError(f"{path}: resolves outside {folder}; refusing to write there")
    return path

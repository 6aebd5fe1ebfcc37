"""Text that can leave the process: every string gazed sends, records or names a file by is
encodable as UTF-8.

JSON lets a client send a lone surrogate (``"\\ud800"``), which Python decodes into a ``str``
that no encoder accepts afterwards (msgpack, a file name, a log line). A request, a ``gazed
detect`` line or a recording that holds one is refused where it comes in (docs/security.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

MAX_DEPTH = 64
"""How deep :func:`unencodable` looks into nested maps and lists (requests are flat; a
deeper value is refused as such by whoever bounds it)."""


def encodable(text: str) -> bool:
    """Whether ``text`` is encodable as UTF-8 (it holds no lone surrogate)."""
    if text.isascii():  # most text, at once: a recording's every line is checked
        return True
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def unencodable(value: Any, name: str = "") -> str | None:
    """The first place in ``value`` (maps, lists and strings, keys included) that holds a
    string not encodable as UTF-8, as a dotted field name (``participant``, ``pages[2]``),
    or None when there is none. Walked without recursion, to :data:`MAX_DEPTH` levels. A
    key that is not a short plain name is quoted (:func:`_key`)."""
    stack: list[tuple[str, Any, int]] = [(name, value, 0)]
    while stack:
        where, item, depth = stack.pop()
        if isinstance(item, str):
            if not encodable(item):
                return where or "the text"
        elif depth < MAX_DEPTH and isinstance(item, Mapping):
            for key, inner in item.items():
                if isinstance(key, str) and not encodable(key):
                    return f"a key in {where}" if where else "a key"
                named = _key(key)
                stack.append((f"{where}.{named}" if where else named, inner, depth + 1))
        elif depth < MAX_DEPTH and isinstance(item, list | tuple):
            stack.extend((f"{where}[{k}]", inner, depth + 1) for k, inner in enumerate(item))
    return None


MAX_KEY_SHOWN = 40
"""The most characters of a key a field's name shows."""


def _key(key: object) -> str:
    """A key as a field's name shows it: as it is when it is a short printable name, else
    its repr, cut at :data:`MAX_KEY_SHOWN` characters. A key is the client's text: one
    with a newline, or thousands of characters, would otherwise make the refusal that
    names it more than one short line."""
    text = str(key)
    if text.isprintable() and len(text) <= MAX_KEY_SHOWN:
        return text
    text = repr(text)
    return text if len(text) <= MAX_KEY_SHOWN else text[: MAX_KEY_SHOWN - 3] + "..."


def refusal(where: str) -> str:
    """The one line that refuses text found by :func:`unencodable` at ``where``."""
    return (
        f"{where}: not UTF-8 text (a lone surrogate such as \\ud800, or bytes that are not "
        "UTF-8); every string must be valid UTF-8"
    )

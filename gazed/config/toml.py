"""A configuration written as TOML, read back within limits, and the meaning of every key."""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Mapping
from typing import Any

from gazed.config.sections import SECTIONS, Config, section_keys

SECRETS = frozenset({("robot", "password")})
"""The keys :func:`to_toml` never writes out (a recording's ``config.toml`` is shared)."""


MAX_TOML_BYTES = 1024 * 1024
"""The largest configuration file read (a full one with every comment is about 7 KB)."""
MAX_DEPTH = 8
"""The deepest nesting of tables and arrays read (a configuration needs 4: the document,
a section, a list of lists such as ``geometry.plane_rotation``)."""
_LONGEST_DOTTED = 64
_DOTTED_RUN = re.compile(
    r"""(?:(?:"[^"\n]*"|'[^'\n]*'|[A-Za-z0-9_-]+)[ \t]*\.[ \t]*)""" + f"{{{_LONGEST_DOTTED}}}"
)
"""A dotted key of more than 64 parts, found before parsing: tomllib takes a time quadratic
in its length to build the tables (a dotted text in a string is refused too, as no value of
a configuration has that many dots; the depth itself is checked after parsing)."""


class TomlLimit(ValueError):
    """Text that is not read as TOML: too large or nested too deeply (the message says
    which, without the source: the caller names it)."""


def parse_toml(text: str) -> dict[str, Any]:
    """``text`` as TOML (a ``tomllib.TOMLDecodeError`` when it is not), refused with
    :class:`TomlLimit` past :data:`MAX_TOML_BYTES` or :data:`MAX_DEPTH`, so that no file or
    ``--set`` value can exhaust the stack, the memory or the time of whoever reads it."""
    if len(text.encode("utf-8", "surrogatepass")) > MAX_TOML_BYTES:
        raise TomlLimit(f"larger than {MAX_TOML_BYTES // 1024} KiB; a configuration is a few KB")
    if _DOTTED_RUN.search(text):
        raise TomlLimit(f"a dotted key of more than {_LONGEST_DOTTED} parts")
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise TomlLimit(f"nested deeper than {MAX_DEPTH} levels") from None
    if _depth(data) > MAX_DEPTH:
        raise TomlLimit(f"nested deeper than {MAX_DEPTH} levels")
    return data


def _depth(value: Any) -> int:
    """How many tables and arrays are nested in ``value``, itself included (iterative: the
    value may be as deep as the stack allows)."""
    deepest = 0
    stack = [(value, 1)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, dict):
            children = list(item.values())
        elif isinstance(item, list):
            children = item
        else:
            continue
        deepest = max(deepest, level)
        if level <= MAX_DEPTH:
            stack.extend((child, level + 1) for child in children)
    return deepest


def to_toml(config: Config) -> str:
    """The configuration as a TOML file, each key with its meaning as a comment; it loads
    back into an equal configuration, but for the :data:`SECRETS`, written empty."""
    docs = describe_keys()
    lines: list[str] = []
    for section, values in config.as_dict().items():
        lines.append(f"[{section}]")
        for key, value in values.items():
            lines.append(f"# {docs[section][key]}")
            if (section, key) in SECRETS:
                lines.append(f'{key} = ""  # secret: not written out')
                continue
            lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    return "[" + ", ".join(_toml_value(v) for v in value) + "]"


def describe_keys() -> Mapping[str, Mapping[str, str]]:
    """Each section's keys with their one-line meaning, for documentation and help."""
    return {
        section: {name: f.metadata["doc"] for name, f in section_keys(section).items()}
        for section in SECTIONS
    }

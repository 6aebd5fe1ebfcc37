"""A configuration written as TOML, and the meaning of every key."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from gazed.config.sections import SECTIONS, Config, section_keys


def to_toml(config: Config) -> str:
    """The configuration as a TOML file, each key with its meaning as a comment; it loads
    back into an equal configuration."""
    docs = describe_keys()
    lines: list[str] = []
    for section, values in config.as_dict().items():
        lines.append(f"[{section}]")
        for key, value in values.items():
            lines.append(f"# {docs[section][key]}")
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

"""Named implementations: a table of short names to ``"module:Attribute"``, resolved lazily.

The robot adapters (``robot_adapters.ADAPTERS``) and the estimators
(``gazed.vision.estimator.ESTIMATORS``) are chosen by name, and an implementation's module
is imported only when it is chosen, so that ``qi`` or ``onnxruntime`` loads only for the
one that runs.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from gazed.errors import ConfigError


def resolve(table: Mapping[str, str], name: str, what: str) -> Any:
    """The attribute ``table[name]`` names, its module imported now; an unknown ``name`` is a
    :class:`ConfigError` that names ``what`` was asked for and what is available."""
    try:
        target = table[name]
    except KeyError:
        available = ", ".join(sorted(table))
        raise ConfigError(f"{what} = {name!r} is not available; available: {available}") from None
    module_name, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module_name), attribute)

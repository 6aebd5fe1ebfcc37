"""Named implementations: a table of short names to ``"module:Attribute"``, resolved lazily.

The robot adapters (``robot_adapters.ADAPTERS``) and the estimators (:data:`ESTIMATORS`)
are chosen by name, and an implementation's module is imported only when it is chosen, so
that ``qi`` or ``onnxruntime`` loads only for the one that runs. The estimators' table is
here, below the configuration, so that ``model.estimator`` is checked against it.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from gazed.errors import ConfigError

ESTIMATORS = {"l2cs": "gazed.vision.l2cs:L2csEstimator"}
"""Each estimator's name (``model.estimator``) and where it is, ``"module:Class"``; the
class is built ``from_config`` (:func:`gazed.vision.estimator.estimator_from_config`)."""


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

"""Pluggable robots: each adapter gives frames with capture times, shows pages and speaks.

Adapters are chosen by name in the configuration (``robot.adapter``) and imported lazily,
so that ``qi`` loads only for Pepper. See :mod:`robot_adapters.base` for the protocol.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from gazed.config import Config
    from robot_adapters.base import RobotAdapter

ADAPTERS = {
    "file": "robot_adapters.file:FileAdapter",
    "webcam": "robot_adapters.webcam:WebcamAdapter",
    "pepper": "robot_adapters.pepper:PepperAdapter",
}


def adapter_from_config(config: Config) -> RobotAdapter:
    """Import the configured adapter and build it from the configuration."""
    name = config.robot.adapter
    if name not in ADAPTERS:
        from robot_adapters.base import AdapterError

        raise AdapterError(
            f"robot.adapter = {name!r} is not available yet; available: {sorted(ADAPTERS)}"
        )
    module_name, _, attribute = ADAPTERS[name].partition(":")
    factory = getattr(importlib.import_module(module_name), attribute)
    adapter: RobotAdapter = factory.from_config(config)
    return adapter

"""The robot adapter a configuration names, built from its ``[robot]`` settings."""

from __future__ import annotations

from typing import TYPE_CHECKING

from gazed.registry import resolve
from robot_adapters import ADAPTERS

if TYPE_CHECKING:
    from gazed.config import Config
    from robot_adapters.base import RobotAdapter


def adapter_from_config(config: Config) -> RobotAdapter:
    """Import the adapter ``robot.adapter`` names (only now: ``qi`` loads only for Pepper)
    and build it from the ``[robot]`` settings."""
    factory = resolve(ADAPTERS, config.robot.adapter, "robot.adapter")
    adapter: RobotAdapter = factory.from_settings(config.robot)
    return adapter

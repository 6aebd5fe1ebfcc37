"""The robot adapter a configuration names, built from its ``[robot]`` settings, and what it
says of itself from them without connecting (:class:`robot_adapters.base.Description`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from gazed.registry import resolve
from robot_adapters import ADAPTERS

if TYPE_CHECKING:
    from gazed.config import Config
    from robot_adapters.base import AdapterKind, Description, RobotAdapter


def adapter_from_config(config: Config) -> RobotAdapter:
    """Import the adapter ``robot.adapter`` names (only now: ``qi`` loads only for Pepper)
    and build it from the ``[robot]`` settings."""
    return _kind(config).from_settings(config.robot)


def described(config: Config) -> Description:
    """What the adapter ``robot.adapter`` names says of itself from the ``[robot]``
    settings: where it is, its tablet, a probe (its module imported, nothing opened)."""
    return _kind(config).describe(config.robot)


def _kind(config: Config) -> AdapterKind:
    kind: AdapterKind = resolve(ADAPTERS, config.robot.adapter, "robot.adapter")
    return kind

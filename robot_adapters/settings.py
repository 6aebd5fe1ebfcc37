"""The robot's settings: which adapter runs, and what each adapter needs to run.

One flat set for every adapter (the ``[robot]`` section of gazed's configuration), each
meaning starting with the adapter that reads it. A setting declares its default, meaning and
allowed values (:func:`setting`); whoever loads settings checks values against them, and
each adapter is built ``from_settings`` a checked :class:`RobotSettings`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from robot_adapters import ADAPTERS


def setting(
    default: Any,
    doc: str,
    *,
    choices: tuple[str, ...] = (),
    low: float | None = None,
    high: float | None = None,
    above: float | None = None,
) -> Any:
    """A field with its meaning and its allowed values as metadata: ``doc``; ``choices`` for
    a string; ``low`` (and ``high``), both included, or ``above`` for a number. A string
    without choices may be any string; a bool is true or false."""
    limits = {"choices": choices, "low": low, "high": high, "above": above}
    return field(default=default, metadata={"doc": doc, **limits})


@dataclass(frozen=True, slots=True)
class RobotSettings:
    """Where frames come from and where pages and speech go."""

    adapter: str = setting("file", "the robot adapter, imported by name", choices=tuple(ADAPTERS))
    url: str = setting("tcp://127.0.0.1:9559", "pepper: the NAOqi address (tcps://IP:9503 for 2.9)")
    video: str = setting("", "file: a video file or a folder of images; relative as model.path")
    pace: str = setting(
        "source",
        "file: the video's own rate, robot.rate_hz, or as fast as possible",
        choices=("source", "fixed", "fast"),
    )
    rate_hz: float = setting(
        10.0, "file: the fixed rate, and the rate of an image folder", above=0.0
    )
    loop: bool = setting(False, "file: start again at the end instead of ending")
    resize: bool = setting(False, "file: resize every frame to 640x480")
    camera: str = setting("0", "webcam: a device index or a video device path")
    user: str = setting("", "pepper, NAOqi 2.9 (tcps://): the user name")
    password: str = setting(
        "",
        "pepper, NAOqi 2.9 (tcps://): the password (else GAZED_ROBOT_PASSWORD, else "
        "robot.password_file); never written into a recording",
    )
    password_file: str = setting(
        "", "pepper, NAOqi 2.9 (tcps://): a file holding the password (its first line)"
    )
    connect_timeout_s: float = setting(5.0, "pepper: give up connecting after this", above=0.0)
    color_space: str = setting(
        "bgr",
        "pepper: the camera's colour space (kBGR 13 or kRGB 11)",
        choices=("bgr", "rgb"),
    )
    fps: int = setting(10, "pepper: the frame rate asked of the top camera (VGA)", low=1)
    keep_still: bool = setting(
        True, "pepper: stop autonomous life, hold the head, restore on close"
    )
    head_yaw_rad: float = setting(0.0, "pepper: the head's yaw while held", low=-2.0, high=2.0)
    head_pitch_rad: float = setting(
        -0.1, "pepper: the head's pitch while held (negative: up)", low=-0.7, high=0.6
    )

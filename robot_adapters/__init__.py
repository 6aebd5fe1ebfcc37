"""Pluggable robots: each adapter gives frames with capture times, shows pages and speaks.

Adapters are chosen by name (``robot.adapter``, a key of :data:`ADAPTERS`) and imported
lazily, so that ``qi`` loads only for Pepper; each is built ``from_settings`` a
:class:`robot_adapters.settings.RobotSettings`. See :mod:`robot_adapters.base` for the
protocol.
"""

ADAPTERS = {
    "file": "robot_adapters.file:FileAdapter",
    "webcam": "robot_adapters.webcam:WebcamAdapter",
    "pepper": "robot_adapters.pepper:PepperAdapter",
}
"""Each adapter's name and where it is, ``"module:Class"``."""

"""The daemon's file descriptor budget: every listener's cap, counted with what it may hold
beyond it, and a reserve the recording, the robot, the model and the events relay's pipe
always have, must fit under ``RLIMIT_NOFILE``, so that no flood of connections can take the
descriptors a session needs. The soft limit is raised to it where the hard limit allows;
where not, gazed says so in one line and does not start (docs/security.md, "Limits at a glance").
"""

from __future__ import annotations

import resource

from gazed.config import Config
from gazed.errors import ConfigError
from gazed.service import connection_gate
from gazed.service.bus import control
from gazed.service.web import console

RESERVE = 256
"""Descriptors kept for everything but the listeners' connections: the recording's files,
the robot's connection, the model, the events relay, ZeroMQ's and asyncio's own."""
CONTROL_HELD = 3 * control.MAX_CONNECTIONS
"""The control socket's connections at their peak: three descriptors for each one piped
(its TCP end, its unix end, and libzmq's end of that); one refused is closed as it is
accepted, holding none."""


def budget(config: Config) -> dict[str, int]:
    """What each part may hold at most: a gated HTTP listener twice its cap (its cap served,
    as many refusals waiting for their answer) and its backlog (accepted in one turn of the
    loop, freed at the next)."""
    backlog = connection_gate.BACKLOG
    parts = {
        "pages": 2 * config.pages.max_connections + backlog,
        "control": CONTROL_HELD,
        "reserve": RESERVE,
    }
    if config.console.enabled:
        parts["console"] = 2 * console.MAX_CONNECTIONS + backlog
    return parts


def ensure_budget(config: Config) -> int:
    """Raise the soft ``RLIMIT_NOFILE`` to the budget if it is lower (and the hard limit
    allows); returns the limit now. A budget above the hard limit is one ConfigError line."""
    parts = budget(config)
    needed = sum(parts.values())
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft >= needed:
        return soft
    if hard == resource.RLIM_INFINITY or hard >= needed:
        resource.setrlimit(resource.RLIMIT_NOFILE, (needed, hard))
        return needed
    shares = ", ".join(f"{name} {count}" for name, count in parts.items())
    raise ConfigError(
        f"file descriptors: gazed needs {needed} ({shares}) and RLIMIT_NOFILE allows {hard}: "
        "raise it (LimitNOFILE= in the unit, ulimit -n) or lower pages.max_connections"
    )

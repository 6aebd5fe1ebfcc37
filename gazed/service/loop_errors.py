"""What the event loop reports by itself, said in proportion.

:class:`LoopErrors` counts the ``accept()`` failures of a process out of descriptors (health's
``accept_failures``) and logs the 1st, 2nd, 4th, 8th... in one line each; everything else the
loop reports goes to its handler as before (docs/security.md, "Page server", Descriptors).
"""

from __future__ import annotations

import asyncio
from typing import Any

import structlog

from gazed.logs import worth_logging

log = structlog.get_logger("gazed.daemon")

OUT_OF_RESOURCES = "socket.accept() out of system resource"
"""asyncio's message for an ``accept()`` that failed with EMFILE, ENFILE, ENOBUFS, ENOMEM
(it retries that listener a second later by itself)."""


class LoopErrors:
    """The running loop's exception handler while :meth:`install`-ed. Out of descriptors,
    asyncio's accept loop reports each failed ``accept()`` with its traceback, up to the
    listen backlog per wake-up: hundreds a second, which trip journald's rate limit and
    hide the lines that matter."""

    def __init__(self) -> None:
        self.accept_failures = 0
        """Connections a listener could not accept for lack of descriptors or memory."""
        self._loop: asyncio.AbstractEventLoop | None = None
        self._before: Any = None

    def install(self) -> None:
        """Handle the running loop's reports until :meth:`remove`."""
        self._loop = asyncio.get_running_loop()
        self._before = self._loop.get_exception_handler()
        self._loop.set_exception_handler(self._handle)

    def remove(self) -> None:
        """Give the loop its handler back."""
        if self._loop is not None:
            self._loop.set_exception_handler(self._before)
            self._loop = None

    def _handle(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        if context.get("message") == OUT_OF_RESOURCES:
            self.accept_failures += 1
            if worth_logging(self.accept_failures):
                error = context.get("exception")
                log.error(
                    "a connection could not be accepted: the process is out of descriptors "
                    "(docs/security.md)",
                    why=getattr(error, "strerror", None) or str(error),
                    accept_failures=self.accept_failures,
                )
            return
        if self._before is not None:
            self._before(loop, context)
        else:
            loop.default_exception_handler(context)

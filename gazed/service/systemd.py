"""systemd's notify protocol (``Type=notify``, ``WatchdogSec=``), written to the socket itself.

``NOTIFY_SOCKET`` names a datagram socket (a path, or ``@name`` in the abstract namespace);
``WATCHDOG_USEC`` says how often systemd expects ``WATCHDOG=1``. Without ``NOTIFY_SOCKET``
(not started by systemd) every call does nothing.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping

import structlog

log = structlog.get_logger("gazed.notify")


class Notifier:
    """Sends ``READY=1``, ``WATCHDOG=1``, ``STOPPING=1`` and status lines to systemd."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self._address = "\0" + address[1:] if address.startswith("@") else address
        usec = env.get("WATCHDOG_USEC", "")
        self.watchdog_s = int(usec) / 1e6 if usec.isdigit() and int(usec) > 0 else None
        """systemd's watchdog interval, None when it is off."""
        self._socket: socket.socket | None = None
        if self._address:
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            # Called from the event loop: a full socket buffer is a logged failure, not a wait.
            self._socket.setblocking(False)

    def send(self, *lines: str) -> None:
        """Send ``KEY=value`` lines in one datagram; failures are logged, never raised."""
        if self._socket is None:
            return
        try:
            self._socket.sendto("\n".join(lines).encode(), self._address)
        except OSError as why:
            log.warning("systemd notification failed", socket=self._address, why=str(why))

    def close(self) -> None:
        """Close the socket."""
        if self._socket is not None:
            self._socket.close()
            self._socket = None

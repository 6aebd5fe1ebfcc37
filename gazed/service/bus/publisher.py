"""Live events on the events socket (a ZeroMQ XPUB the events relay holds): multipart
``[topic, msgpack map]`` (docs/events.md).

Every payload carries ``v`` (the schema version), ``seq`` (one counter per session, across
topics), ``t`` (seconds on the frame clock) and ``session``. Sending never waits: a slow
subscriber loses messages beyond the high-water mark, the pipeline never slows down for it.
"""

from __future__ import annotations

import asyncio
import socket
import subprocess  # nosec B404
import sys
from typing import Any, TypeVar

import msgpack
import structlog

from gazed.errors import ConfigError, GazedError
from gazed.logs import worth_logging
from gazed.service.bus.curve import ServerCurve
from gazed.service.bus.events import SCHEMA_VERSION, Event, Listener, Payload
from gazed.service.bus.sockets import check_option, warn_if_exposed

log = structlog.get_logger("gazed.events")

P = TypeVar("P", bound=Payload)

RELAY_START_S = 10.0
"""How long the events relay has to bind and say so (it starts in well under a second)."""
RELAY_CHECK_S = 0.1
"""How often :meth:`EventPublisher.guard` checks that the relay runs."""
RELAY_STOP_S = 2.0
"""How long the relay has to exit once its channel is closed, before it is killed."""


class EventPublisher:
    """Numbers, stamps and publishes events; also hands each one to in-process listeners.

    The socket itself is held by the events relay, a process of its own
    (:mod:`gazed.service.bus.relay`: what subscribers do grows the relay, never the daemon);
    this side (the one use of :mod:`subprocess` in gazed: bandit B404) sends it each
    event over a Unix socket pair without waiting, and
    :meth:`guard` starts a new relay at the same address when one ends. With ``curve``
    the socket is a CURVE server allowing only ``curve.allowed_clients``. ``floods``
    counts the socket's resets and the relay's restarts; ``dropped`` the events the relay
    could not take in time."""

    def __init__(self, endpoint: str, hwm: int = 1000, *, curve: ServerCurve | None = None) -> None:
        check_option(hwm, "events.hwm")
        secrets = None if curve is None else curve_fields(curve)
        self._settings = {"endpoint": endpoint, "hwm": hwm, "curve": secrets}
        self.session = ""
        self.floods = 0
        self.subscribers = 0
        """The connections on the events socket, as the relay last said."""
        self.dropped = 0
        self.listener_failures = 0
        """Events a listener (the console's view, the LSL outlets, a caller's) failed on."""
        self.unpublishable = 0
        """Events msgpack could not pack, sent to no one (health's ``events_unpublishable``)."""
        self._seq = 0
        self._listeners: list[Listener] = []
        self._closed = False
        self._unbound = False
        self._relay: subprocess.Popen[bytes] | None = None
        self._channel: socket.socket | None = None
        self.endpoint = self._start(endpoint)
        warn_if_exposed(endpoint, "events.pub", secured=curve is not None)

    @property
    def relay_pid(self) -> int | None:
        """The events relay's process id (None while it is started again, or closed)."""
        return None if self._relay is None else self._relay.pid

    def listen(self, listener: Listener) -> None:
        """Call ``listener(event)`` for every event, in order (the demo's timeline)."""
        self._listeners.append(listener)

    def begin(self, session: str) -> None:
        """A new session: its own id and a sequence counter from 0."""
        self.session = session
        self._seq = 0

    def publish(self, payload: P, t_s: float | None) -> Event[P]:
        """Send one event now, never blocking: ``payload`` (built by
        :mod:`gazed.service.bus.payloads`) in this session's envelope; returns the event
        as sent (``t_s`` None: the frame clock is not known yet, no frame has arrived)."""
        event = Event(v=SCHEMA_VERSION, seq=self._seq, t=t_s, session=self.session, payload=payload)
        topic = payload.topic
        self._seq += 1
        try:
            packed = msgpack.packb(event.fields(), use_bin_type=True)
        except (TypeError, ValueError, OverflowError) as why:
            # A value msgpack cannot carry got past the checks of what comes in: the event
            # is not sent, to anyone (its seq stays taken: a gap subscribers can see), and
            # the service goes on; nothing a client sends may end the daemon.
            self.unpublishable += 1
            if worth_logging(self.unpublishable):
                log.error(
                    "an event could not be packed: not sent",
                    topic=topic.value,
                    why=str(why),
                    unpublishable=self.unpublishable,
                )
            return event
        self._send(topic.encode(), packed)
        for listener in self._listeners:
            try:
                listener(event)
            except Exception:  # publish runs per frame, in the pipeline: it must go on
                self.listener_failures += 1
                if worth_logging(self.listener_failures):
                    log.exception(
                        "an event listener failed",
                        topic=topic.value,
                        failures=self.listener_failures,
                    )
        return event

    def _send(self, topic: bytes, packed: bytes) -> None:
        channel = self._channel
        if channel is None:  # the relay is being started again
            self.dropped += 1
            return
        self._reports(channel)
        try:
            channel.send(bytes([len(topic)]) + topic + packed)
        except BlockingIOError:  # the relay is behind: like a full PUB queue, drop it
            self.dropped += 1
        except OSError:  # the relay has ended; guard() starts another
            self.dropped += 1

    def _reports(self, channel: socket.socket) -> None:
        """Read what the relay has said since (floods)."""
        while True:
            try:
                packet = channel.recv(4096)
            except (BlockingIOError, OSError):
                return
            if not packet:
                return
            said = msgpack.unpackb(packet)
            if "subscribers" in said:
                self.subscribers = int(said["subscribers"])
            if "flood" in said:
                self.floods += 1
                log.warning(
                    "subscription flood on the events socket: it was reset, subscribers "
                    "reconnect, and the address that sent most of it is refused for a "
                    "while; set events.curve_server_secret to keep unknown clients out "
                    "(docs/security.md)",
                    endpoint=self.endpoint,
                    floods=self.floods,
                    banned=said.get("banned"),
                    ban_s=said.get("ban_s"),
                )

    async def guard(self) -> None:
        """Start the relay again, at the same address, whenever it has ended (a task of the
        daemon's TaskGroup, cancelled at the end)."""
        while True:
            await asyncio.sleep(RELAY_CHECK_S)
            relay, channel = self._relay, self._channel
            if channel is not None:
                self._reports(channel)
            if relay is not None and relay.poll() is None:
                continue
            if relay is not None:  # it has ended (None: a start that failed is retried)
                self.floods += 1
                log.warning(
                    "the events relay ended (a subscription flood faster than its reset, "
                    "or a crash) and is started again: subscribers reconnect",
                    exit_code=relay.returncode,
                    floods=self.floods,
                )
            self._stop_relay()
            try:
                await asyncio.to_thread(self._start, self.endpoint)
            except GazedError as why:  # the port was taken meanwhile: try again
                if not self._unbound:
                    log.error("the events relay cannot start again", why=str(why))
                self._unbound = True
                continue
            self._unbound = False

    def _start(self, endpoint: str) -> str:
        """Start a relay, hand it its settings and wait until it has bound; returns the
        address bound. A bind it cannot do is one ConfigError line."""
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            # bandit B603: this interpreter and this package's module, no shell, no input.
            relay = subprocess.Popen(  # nosec B603
                [sys.executable, "-m", "gazed.service.bus.relay", str(theirs.fileno())],
                pass_fds=[theirs.fileno()],
                stdin=subprocess.DEVNULL,
            )
        finally:
            theirs.close()
        ours.settimeout(RELAY_START_S)
        try:
            ours.send(msgpack.packb({**self._settings, "endpoint": endpoint}))
            said = msgpack.unpackb(ours.recv(65536) or msgpack.packb({}))
        except (OSError, ValueError) as why:
            said = {"error": f"the events relay did not start ({why})"}
        if "bound" not in said or self._closed:  # closed meanwhile, in guard()'s thread
            ours.close()
            stop(relay, RELAY_STOP_S)
            raise ConfigError(str(said.get("error", "the events relay was stopped at start")))
        ours.setblocking(False)
        self._relay, self._channel = relay, ours
        return str(said["bound"])

    def _stop_relay(self) -> None:
        channel, relay = self._channel, self._relay
        self._channel = self._relay = None
        self.subscribers = 0
        if channel is not None:
            channel.close()  # the relay exits when it reads the end
        if relay is not None:
            stop(relay, RELAY_STOP_S)

    def close(self) -> None:
        """Stop the relay (unsent events are dropped), within :data:`RELAY_STOP_S`."""
        self._closed = True
        self._stop_relay()


def curve_fields(curve: ServerCurve) -> list[Any]:
    """The CURVE settings as the relay takes them: the keys and the allowed clients'
    folder (its absolute path: the relay may resolve it after a restart)."""
    return [curve.keys.public, curve.keys.secret, str(curve.allowed_clients.absolute())]


def stop(process: subprocess.Popen[bytes], timeout_s: float) -> None:
    """Wait up to ``timeout_s`` for ``process`` to exit, then kill it."""
    try:
        process.wait(timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()

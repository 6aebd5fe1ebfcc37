"""The events relay: the process that holds the events socket, so that what subscribers do
cannot grow the daemon (docs/security.md, "Subscription floods").

The daemon starts it (``python -m gazed.service.bus.relay FD``) and hands it the socket's
settings, then every event, over a Unix socket pair; the relay publishes them on a guarded
XPUB (:class:`GuardedPublisher`), reports back on the pair and exits when the daemon closes it.
"""

from __future__ import annotations

import contextlib
import resource
import signal
import socket as sockets
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import zmq
from zmq.utils.monitor import parse_monitor_message

from gazed.errors import ConfigError
from gazed.service.bus.curve import KeyPair, ServerCurve, make_server, start_authenticator
from gazed.service.bus.events import Topic
from gazed.service.bus.sockets import INT32_MAX, bind_quietly, set_option

SUBSCRIPTION_MAX_BYTES = 1024
"""The largest message a subscriber may send, its handshake's included (CURVE's INITIATE is
about 300 bytes; a subscription is a flag byte or a short command name and a topic prefix,
and the longest topic is 11 bytes): a larger one disconnects the subscriber."""
FLOOD_PER_S = 1000
"""Subscription messages the relay takes in one second before it treats them as a flood:
a real subscriber sends one per topic when it connects, and again when it reconnects."""
ZAP_DOMAIN = b"gazed"
"""Set on a socket without CURVE, so that the ZAP handler (which refuses banned addresses)
is asked at its NULL handshakes too."""
DRAIN_S = 0.05
"""How long the relay waits for an event before it reads pending subscriptions anyway."""
DATA_LIMIT_MB = 256
"""The relay's data segment cap (``RLIMIT_DATA``): it needs about 40 MB, the rest is room
for one burst of subscriptions before the flood reset."""
MAX_CONNECTIONS = 256
"""Connections the events socket holds at once (subscribers are a few); at this many it is
reset, as for a subscription flood."""
HANDSHAKE_S = 3.0
"""How long a connection has to complete its ZeroMQ handshake (``ZMQ_HANDSHAKE_IVL``)."""
LAST_EVENTS_S = 0.5
"""How long the events still queued when the daemon closes the channel have to go out
(``ZMQ_LINGER``), within the daemon's wait for the relay (``RELAY_STOP_S``)."""
BAN_S = 60.0
"""How long the address that sent most of a flood is refused at the handshake."""
EVENTS_PER_WAKE = 256
"""Events forwarded at most between two reads of the subscriptions."""


def admitted(subscription: bytes) -> bool:
    """Whether a subscription can match a topic: the empty prefix or a prefix of one.
    Others match nothing, so refusing them changes nothing a subscriber sees."""
    return any(topic.encode().startswith(subscription) for topic in Topic)


def report(channel: sockets.socket, **fields: Any) -> None:
    """Tell the daemon something (one msgpack map per packet): that the socket is bound,
    that it could not be, that it was reset (a flood, the connections' cap), or how many
    connections it has now (its monitor's events)."""
    channel.send(msgpack.packb(fields))


class GuardedPublisher:
    """The XPUB that applies only subscriptions that can match a topic, and is reset on a
    flood (docs/security.md, "Subscription floods"). ``clock`` (seconds, monotonic) times
    the flood window; ``on_flood(floods, address)`` is told of each reset, with the address
    that sent most of the flood (None when unknown)."""

    def __init__(
        self,
        context: zmq.Context[Any],
        endpoint: str,
        hwm: int,
        curve: ServerCurve | None,
        *,
        on_flood: Callable[[int, str | None], None],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._context, self._hwm, self._curve = context, hwm, curve
        self._on_flood, self._clock = on_flood, clock
        self._socket: zmq.Socket[Any] | None = self._open()
        self.endpoint = bind_quietly(self._socket, endpoint, "events.pub")
        self._monitor: zmq.Socket[Any] | None = self._watch(self._socket)
        self._peers: set[int] = set()
        """The connections open on the socket, by their file descriptors (the monitor's
        accepted and disconnected events)."""
        self.floods = 0
        self.unbound: str | None = None
        self._window_start, self._window_count = clock(), 0
        self._senders: Counter[str] = Counter()

    def _open(self) -> zmq.Socket[Any]:
        socket: zmq.Socket[Any] = self._context.socket(zmq.XPUB)
        set_option(socket, zmq.SNDHWM, self._hwm, "events.hwm")
        set_option(socket, zmq.XPUB_MANUAL, 1, "events.pub")
        set_option(socket, zmq.MAXMSGSIZE, SUBSCRIPTION_MAX_BYTES, "events.pub")
        set_option(socket, zmq.HANDSHAKE_IVL, round(HANDSHAKE_S * 1000), "events.pub")
        if self._curve is not None:
            make_server(socket, self._curve)
        else:  # a CURVE handshake always asks the ZAP handler; a NULL one only with a domain
            socket.zap_domain = ZAP_DOMAIN
        return socket

    @staticmethod
    def _watch(socket: zmq.Socket[Any]) -> zmq.Socket[Any]:
        return socket.get_monitor_socket(zmq.EVENT_ACCEPTED | zmq.EVENT_DISCONNECTED)

    @property
    def socket(self) -> zmq.Socket[Any] | None:
        """The XPUB, or None between a reset and the bind that follows it."""
        return self._socket

    @property
    def monitor(self) -> zmq.Socket[Any] | None:
        """The XPUB's monitor (its connections come and go), None with no XPUB."""
        return self._monitor

    @property
    def peers(self) -> int:
        """How many connections the events socket has (subscribers, and any client that
        connected and has not gone yet)."""
        return len(self._peers)

    def count_peers(self) -> None:
        """Read the monitor's events: connections accepted and gone."""
        monitor = self._monitor
        while monitor is not None:
            try:
                event = parse_monitor_message(monitor.recv_multipart(zmq.NOBLOCK))
            except zmq.Again:
                return
            if event["event"] == zmq.EVENT_ACCEPTED:
                self._peers.add(event["value"])
            elif event["event"] == zmq.EVENT_DISCONNECTED:
                self._peers.discard(event["value"])
            if len(self._peers) >= MAX_CONNECTIONS:
                # Idle connections by the hundred: reset, as for a flood (no one address
                # to ban: the monitor names descriptors, not peers).
                self.floods += 1
                self._on_flood(self.floods, None)
                self._close_socket()
                return

    def _close_socket(self) -> None:
        """Close the XPUB and its monitor: every connection goes with them."""
        if self._socket is not None:
            self._socket.disable_monitor()
            self._socket.close()
            self._socket = None
        if self._monitor is not None:
            self._monitor.close()
            self._monitor = None
        self._peers.clear()

    def send(self, topic: bytes, payload: bytes) -> None:
        """Publish one event, never waiting (a subscriber's full queue loses it)."""
        self.admit()
        if self._socket is not None:
            self._socket.send_multipart([topic, payload], flags=zmq.NOBLOCK)

    def admit(self) -> None:
        """Read the subscriptions waiting on the socket: apply those that can match a
        topic; on a flood, close the socket (it is bound again on the next call)."""
        if self._socket is None:
            self._rebind()
            return
        now = self._clock()
        if now - self._window_start >= 1.0:
            self._window_start, self._window_count = now, 0
            self._senders.clear()
        while self._window_count <= FLOOD_PER_S:
            try:
                frame = self._socket.recv(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            self._window_count += 1
            with contextlib.suppress(zmq.ZMQError):  # a transport without addresses
                self._senders[str(frame.get("Peer-Address"))] += 1
            message = frame.bytes
            flag, prefix = message[:1], message[1:]
            if flag in (b"\x00", b"\x01") and admitted(prefix):
                option = zmq.SUBSCRIBE if flag == b"\x01" else zmq.UNSUBSCRIBE
                try:  # XPUB_MANUAL: applies to the subscriber whose message was read last
                    self._socket.setsockopt(option, prefix)
                except zmq.ZMQError:  # who sent it has gone meanwhile
                    continue
        self.floods += 1
        most = self._senders.most_common(1)
        self._on_flood(self.floods, most[0][0] if most else None)
        self._senders.clear()
        # ZeroMQ frees the port in its own thread: the next call binds it again.
        self._close_socket()

    def _rebind(self) -> None:
        try:
            socket = self._open()
            bind_quietly(socket, self.endpoint, "events.pub")
        except ConfigError as why:  # another program took the port meanwhile: try again
            self.unbound = str(why)
            return
        self._socket, self.unbound = socket, None
        self._monitor = self._watch(socket)
        self._window_start, self._window_count = self._clock(), 0
        self._senders.clear()

    def close(self, *, linger_s: float = 0.0) -> None:
        """Close the socket; events not sent within ``linger_s`` are dropped."""
        if self._socket is not None:
            self._socket.setsockopt(zmq.LINGER, round(linger_s * 1000))
        self._close_socket()


class Bans:
    """Addresses refused at the handshake (the ZAP handler's deny list) for
    :data:`BAN_S` after they flooded; then let in again (an address may change hands)."""

    def __init__(self, authenticator: Any, clock: Callable[[], float] = time.monotonic) -> None:
        self._authenticator = authenticator
        self._clock = clock
        self._until: dict[str, float] = {}

    def ban(self, address: str) -> None:
        """Refuse ``address`` from now on, for :data:`BAN_S`."""
        self._authenticator.deny(address)
        self._until[address] = self._clock() + BAN_S

    def lift_expired(self) -> None:
        """Let in again the addresses whose ban has run out."""
        now = self._clock()
        for address, until in list(self._until.items()):
            if now >= until:
                # pyzmq (27) has no public way to lift a deny, nor a ``denylist``: the
                # relay ended with an AttributeError each time a ban ran out.
                self._authenticator._denied.discard(address)
                del self._until[address]


def settings(packet: bytes) -> tuple[str, int, ServerCurve | None]:
    """The daemon's first packet: the endpoint, the high-water mark and the CURVE keys
    (sent here rather than on the command line, which every local user can read)."""
    fields = msgpack.unpackb(packet)
    curve = None
    if fields["curve"] is not None:
        public, secret, allowed = fields["curve"]
        curve = ServerCurve(KeyPair(public, secret), Path(allowed))
    hwm = fields["hwm"]
    if not isinstance(hwm, int) or not 0 <= hwm <= INT32_MAX:
        raise ConfigError(f"events.hwm = {hwm!r}: must be an integer from 0 to {INT32_MAX}")
    return str(fields["endpoint"]), hwm, curve


def serve(channel: sockets.socket) -> None:
    """Bind, report, then forward events until the daemon closes its end."""
    endpoint, hwm, curve = settings(channel.recv(65536))
    context: zmq.Context[Any] = zmq.Context()
    authenticator = start_authenticator(context, curve)
    bans = Bans(authenticator)

    def on_flood(floods: int, address: str | None) -> None:
        if address is not None:
            bans.ban(address)
        report(channel, flood=floods, banned=address, ban_s=BAN_S)

    try:
        publisher = GuardedPublisher(context, endpoint, hwm, curve, on_flood=on_flood)
    except ConfigError as why:
        report(channel, error=str(why))
        return
    report(channel, bound=publisher.endpoint)
    channel.setblocking(False)
    poller = zmq.Poller()
    poller.register(channel, zmq.POLLIN)
    peers = 0
    linger_s = 0.0
    try:
        while True:
            watched = [s for s in (publisher.socket, publisher.monitor) if s is not None]
            for socket in watched:
                poller.register(socket, zmq.POLLIN)
            ready = dict(poller.poll(round(DRAIN_S * 1000)))
            for socket in watched:
                poller.unregister(socket)
            if channel.fileno() in ready and not forward(channel, publisher):
                linger_s = LAST_EVENTS_S  # the daemon's last events are on their way
                return
            publisher.admit()
            if publisher.monitor is not None and publisher.monitor in ready:
                publisher.count_peers()
            if publisher.peers != peers:
                with contextlib.suppress(BlockingIOError):  # said again at the next poll
                    report(channel, subscribers=publisher.peers)
                    peers = publisher.peers
            bans.lift_expired()
    finally:
        publisher.close(linger_s=linger_s)
        authenticator.stop()
        context.term()


def forward(channel: sockets.socket, publisher: GuardedPublisher) -> bool:
    """Publish the events waiting on the channel; False once the daemon has closed it."""
    for _ in range(EVENTS_PER_WAKE):
        try:
            packet = channel.recv(1 << 20)
        except BlockingIOError:
            return True
        except ConnectionError:
            return False
        if not packet:
            return False
        length = packet[0]
        publisher.send(packet[1 : 1 + length], packet[1 + length :])
    return True


def main(argv: list[str]) -> int:
    """``python -m gazed.service.bus.relay FD``: FD is the relay's end of the socket pair."""
    # The group's signals are the daemon's to act on: a Ctrl-C and systemd's
    # KillMode=control-group signal the whole group, and the daemon's last events (session
    # ended, reason shutdown) come after its signal. The relay outlives them and ends with
    # its channel, which a daemon that dies closes all the same.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    limit = DATA_LIMIT_MB << 20
    resource.setrlimit(resource.RLIMIT_DATA, (limit, limit))
    channel = sockets.socket(fileno=int(argv[1]))
    try:
        serve(channel)
    finally:
        channel.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))

"""The bus room: the events' contract, their publisher and relay, the control socket, CURVE,
the LSL outlets and the ZeroMQ socket helpers (docs/events.md)."""

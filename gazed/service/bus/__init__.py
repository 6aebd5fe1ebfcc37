"""The bus room: the events' contract, their payloads and wire form, their publisher and
relay, the control requests and socket, CURVE, the LSL outlets and the ZeroMQ socket helpers
(docs/events.md)."""

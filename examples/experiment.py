"""A complete experiment with gazed.client: the calibration check, then N participants, each
reading in both conditions, the order counterbalanced (odd participants gaze first, even
button first); Enter (or --marks-at) marks "finished reading now". Run it against a running
``gazed run`` (docs/client.md):

    python examples/experiment.py --config configs/pepper.toml --participants 4
    python examples/experiment.py --events tcp://127.0.0.1:5570 --control tcp://127.0.0.1:5571

Each session runs to its end; one line is printed per page, mark and session.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from typing import Any

from gazed.client import Client, GazedError, Keys, Mark, PageAdvanced, SessionEnded

CONDITIONS = ("gaze", "button")


def order(number: int) -> tuple[str, ...]:
    """Participant ``number``'s conditions (1-based): alternately gaze and button first."""
    return CONDITIONS if number % 2 else CONDITIONS[::-1]


def marker(gazed: Client, marks_at: list[float]) -> threading.Thread:
    """Marks at the seconds of ``marks_at`` after each session's start, or, without them,
    on each Enter on stdin. Its own client: one client's events are read by one reader."""

    def marks() -> None:
        with Client(gazed.endpoints.events, gazed.endpoints.control, gazed.endpoints.curve) as own:
            if not marks_at:
                for _ in sys.stdin:
                    _mark(own, "key")
                return
            while True:
                own.wait_for("session", lambda e: e.payload.event == "started")
                began = time.monotonic()
                for at in marks_at:
                    time.sleep(max(0.0, began + at - time.monotonic()))
                    _mark(own, f"at {at:g} s")

    return threading.Thread(target=marks, daemon=True)


def _mark(gazed: Client, label: str) -> None:
    try:
        gazed.mark(label)
    except GazedError as why:  # no page on screen, or too soon after the last one
        print(f"  mark not taken: {why}", flush=True)


def session(gazed: Client, participant: str, condition: str) -> str:
    """One session, to its end; returns why it ended."""
    session_id = gazed.start(participant, condition)
    print(f"{participant} {condition}: session {session_id}", flush=True)
    for event in gazed.events({"page", "mark", "session"}):
        payload: Any = event.payload
        if isinstance(payload, PageAdvanced):
            print(f"  page {payload.page} advanced ({payload.reason})", flush=True)
        elif isinstance(payload, Mark):
            print(f"  page {payload.page} marked ({payload.label})", flush=True)
        elif isinstance(payload, SessionEnded) and event.session == session_id:
            print(f"{participant} {condition}: ended ({payload.reason})", flush=True)
            return payload.reason
    raise AssertionError("events() never ends")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", help="gazed run's configuration (its sockets and keys)")
    parser.add_argument("--events", default="tcp://127.0.0.1:5570", help="events.pub")
    parser.add_argument("--control", default="tcp://127.0.0.1:5571", help="events.control")
    parser.add_argument("--key", help="CURVE: this client's .key_secret file")
    parser.add_argument("--server-key", help="CURVE: the daemon's public .key file")
    parser.add_argument("--participants", type=int, default=2, help="how many (default 2)")
    parser.add_argument("--prefix", default="p", help="participant ids: p01, p02, ...")
    parser.add_argument(
        "--marks-at",
        type=float,
        nargs="*",
        default=[],
        metavar="S",
        help="mark at these seconds after each session's start, instead of on Enter",
    )
    args = parser.parse_args(argv)
    try:
        if args.config:
            gazed = Client.from_config(args.config, key=args.key, server_key=args.server_key)
        else:
            keys = Keys(args.key, args.server_key) if args.key and args.server_key else None
            gazed = Client(args.events, args.control, keys)
        with gazed:
            marker(gazed, args.marks_at).start()
            for number in range(1, args.participants + 1):
                participant = f"{args.prefix}{number:02d}"
                check = gazed.calibrate(participant)
                print(
                    f"{participant}: calibration {check.calibration}: face hit rate "
                    f"{check.face.hit_rate}, tablet {check.tablet.hit_rate}",
                    flush=True,
                )
                for condition in order(number):
                    session(gazed, participant, condition)
    except GazedError as why:
        print(f"experiment: {why}", file=sys.stderr)
        return why.exit_code
    print(f"experiment: {args.participants} participants done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

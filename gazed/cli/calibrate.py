"""``gazed calibrate``: the calibration check, asked of a running daemon (docs/calibration.md)."""

from __future__ import annotations

import argparse
import asyncio
from typing import TYPE_CHECKING, Any

from gazed.cli.client import curve_options
from gazed.cli.options import Subparsers, config_options, json_line
from gazed.config import load_config
from gazed.errors import EXIT_OK, RequestError

if TYPE_CHECKING:
    from gazed.service.bus.curve import ClientCurve

ANSWER_S = 3.0
"""How long the daemon has to answer ``status`` before it is taken not to be running."""
SLACK_S = 5.0
"""How much longer than the check's own bound its reply is waited for."""


def register(commands: Subparsers) -> None:
    """Add ``gazed calibrate``."""
    calibrate = commands.add_parser(
        "calibrate",
        help="the calibration check: hit rates, offsets and the adaptive correction",
        description="Ask the running daemon of this configuration for the calibration check "
        "(between sessions): the robot asks the participant to look at its eyes, then at a "
        "dot in the middle of its tablet; print per target the hit rate of the paper's AOIs, "
        "the median offset, and whether the adaptive detector's correction brings the hit "
        'rates up. A later session of the participant with detector.kind = "adaptive" '
        "starts from it. Exit 1 when the daemon is not there or refuses.",
    )
    config_options(calibrate)
    calibrate.add_argument("--participant", default="", help="the participant id")
    calibrate.add_argument("--json", action="store_true", help="the reply as one JSON object")
    curve_options(calibrate)
    calibrate.set_defaults(handler=_calibrate)


def _calibrate(args: argparse.Namespace) -> int:
    from gazed.core.calibration import describe
    from gazed.service.bus.curve import client_curve
    from gazed.service.session.calibration import time_bound_s

    config = load_config(args.config, args.overrides)
    curve = client_curve(args.key, args.server_key)
    endpoint = config.events.control
    wait_s = time_bound_s(config) + SLACK_S
    reply = asyncio.run(_ask(endpoint, args.participant, wait_s, curve))
    if args.json:
        print(json_line(reply))
        return EXIT_OK
    print(f"calibration check {reply['calibration']} of participant {reply['participant']!r}")
    for line in describe(reply):
        print(f"  {line}")
    if reply.get("recording"):
        print(f"  recording: {reply['recording']}")
    return EXIT_OK


async def _ask(
    endpoint: str, participant: str, wait_s: float, curve: ClientCurve | None
) -> dict[str, Any]:
    """The check's reply; :class:`RequestError` when nobody answers or the daemon refuses."""
    from gazed.service.bus.control import request
    from gazed.service.bus.requests import Calibrate, Status

    # A status first: a daemon that is not there is told in seconds, not after the check's
    # whole bound.
    try:
        await request(endpoint, Status().message(), ANSWER_S, curve=curve)
    except TimeoutError as why:
        raise RequestError(f"{why} (the configuration's events.control)") from None
    try:
        reply = await request(endpoint, Calibrate(participant).message(), wait_s, curve=curve)
    except TimeoutError as why:
        raise RequestError(str(why)) from None
    if not reply.get("ok"):
        raise RequestError(str(reply.get("error", "the daemon refused")))
    return reply

"""``gazed config``: the effective configuration, every default filled in."""

from __future__ import annotations

import argparse
import sys

from gazed.cli.options import Subparsers, config_options
from gazed.config import load_config, to_toml
from gazed.errors import EXIT_OK


def register(commands: Subparsers) -> None:
    """Add ``gazed config``."""
    show = commands.add_parser(
        "config",
        help="print the effective configuration",
        description="Validate a configuration and print it with every default filled in, "
        "as TOML with the meaning of each key.",
    )
    config_options(show)
    show.set_defaults(handler=_show)


def _show(args: argparse.Namespace) -> int:
    sys.stdout.write(to_toml(load_config(args.config, args.overrides)))
    return EXIT_OK

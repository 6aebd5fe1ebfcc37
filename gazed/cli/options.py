"""What the commands share: argument types, ``--config``/``--set``, recording folders,
progress, JSON lines, and the commands they suggest as the user would type them."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import sys
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, NoReturn, TypeAlias

from gazed.errors import EXIT_BAD_INPUT

MAX_PAGES = 1000

Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"
"""What ``add_subparsers`` returns; each command module's ``register`` adds to it."""


class Parser(argparse.ArgumentParser):
    """argparse with usage errors on one line and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: {message}\n")


def typed(command: str) -> str:
    """``gazed COMMAND`` as it works pasted into this shell: with the path of this gazed's
    script (``.venv/bin/gazed`` under the working folder, absolute elsewhere) when it runs
    from a virtual environment that is not active, whose script the shell would not find."""
    return f"{_gazed()} {command}"


def _gazed() -> str:
    if sys.prefix == sys.base_prefix:  # no virtual environment: pip put gazed on PATH
        return "gazed"
    script = Path(sys.prefix) / "bin" / "gazed"
    found = shutil.which("gazed")
    if not script.is_file() or (found is not None and os.path.samefile(found, script)):
        return "gazed"
    with contextlib.suppress(ValueError):  # not under the working folder
        return str(script.relative_to(Path.cwd()))
    return str(script)


def json_line(value: Any) -> str:
    """``value`` as one line of JSON, ``-0.0`` written ``0.0`` (an offset of nothing that
    rounds from below is no direction)."""
    return json.dumps(_no_negative_zero(value))


def _no_negative_zero(value: Any) -> Any:
    if isinstance(value, float):
        return value + 0.0  # -0.0 + 0.0 is 0.0
    if isinstance(value, Mapping):
        return {key: _no_negative_zero(each) for key, each in value.items()}
    if isinstance(value, list | tuple):
        return [_no_negative_zero(each) for each in value]
    return value


def config_options(parser: argparse.ArgumentParser) -> None:
    """``--config FILE`` and the repeatable ``--set SECTION.KEY=VALUE``."""
    parser.add_argument("--config", type=Path, help="a TOML configuration (default: built in)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a key with a TOML literal, e.g. --set detector.tau_e=0.3 (repeatable)",
    )


def count(low: int, high: int) -> Callable[[str], int]:
    """An integer from ``low`` to ``high``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text} must be from {low} to {high}")
        return value

    return parse


pages = count(1, MAX_PAGES)


def value_list(kind: Callable[[str], float], *, zero: bool = False) -> Callable[[str], list[Any]]:
    """Comma-separated values, each > 0 (or >= 0 with ``zero``)."""

    def parse(text: str) -> list[Any]:
        try:
            parsed = [kind(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected values like 1,3,5") from None
        if not parsed or any(
            not math.isfinite(v) or v < 0 or (v == 0 and not zero) for v in parsed
        ):
            raise argparse.ArgumentTypeError(f"{text!r}: expected values {'>=' if zero else '>'} 0")
        return parsed

    return parse


def positive(text: str) -> float:
    """A finite number > 0."""
    value = non_negative(text)
    if value == 0:
        raise argparse.ArgumentTypeError(f"{text} must be > 0")
    return value


def non_negative(text: str) -> float:
    """A finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number >= 0")
    return value


class Progress:
    """A progress bar on stderr, on a terminal only: call it with the count done so far."""

    def __init__(self, total: int | None, bar: Any = None) -> None:
        self.total = total
        """The steps to do, None when unknown."""
        self._bar = bar  # a tqdm bar, or None: nothing to show

    def __call__(self, done: int) -> None:
        if self._bar is not None:
            self._bar.update(done - self._bar.n)

    def note(self, text: str) -> None:
        """A line on stderr, on a terminal above the bar (which stays whole), else alone."""
        if self._bar is None:
            print(text, file=sys.stderr, flush=True)
        else:
            self._bar.write(text, file=sys.stderr)


@contextlib.contextmanager
def progress(total: int | None, what: str, *, quiet: bool = False) -> Iterator[Progress]:
    """The one progress bar of every long command: ``total`` steps (None: unknown) of
    ``what`` ("sessions", "points"), shown on stderr when it is a terminal; nothing in a
    log or a pipe, nor when ``quiet`` (``--json``: a program reads the output)."""
    if quiet or not sys.stderr.isatty():
        yield Progress(total)
        return
    from tqdm import tqdm

    # A terminal that says it has no width (some serial consoles) gets 80 columns, not none.
    sized = {"dynamic_ncols": True} if os.get_terminal_size(sys.stderr.fileno()).columns else {}
    with tqdm(total=total, unit=f" {what}", file=sys.stderr, ncols=80, **sized) as bar:
        yield Progress(total, bar)

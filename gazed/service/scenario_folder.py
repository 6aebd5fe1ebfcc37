"""A scenario on disk: a folder with ``scenario.toml`` and the pages it lists.

``scenario.toml`` names the pages in order; each is an HTML file (or image) inside the
folder, or a URL, with the sentence the robot says before showing it and optionally its
own timeout. ``scenario.path`` may name the folder or the TOML file itself; an empty path
is the shipped first-day-at-work scenario.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Final

from gazed.config import duration
from gazed.config.toml import MAX_TOML_BYTES, TomlLimit, parse_toml
from gazed.core.timebase import to_us
from gazed.errors import ConfigError

SCENARIO_FILE = "scenario.toml"
SHIPPED = "first-day-at-work"
PAGE_KEYS = {"file", "url", "say", "timeout_s"}
ASSET_SUFFIXES: Final = frozenset(
    {".html", ".htm", ".css", ".js", ".png", ".jpg", ".jpeg", ".gif", ".svg", ".webp", ".ico"}
    | {".woff", ".woff2", ".ttf", ".otf", ".mp3", ".mp4", ".webm", ".ogg", ".wav"}
)
"""What a scenario's folder serves: its pages and their assets, nothing else."""


@dataclass(frozen=True, slots=True)
class ScenarioPage:
    """One page of a scenario."""

    number: int
    """1-based position."""
    say: str
    """The sentence said before the page is shown (the transition)."""
    file: str | None
    """A file inside the scenario folder (relative, with forward slashes), or None."""
    url: str | None
    """An external URL, or None."""
    timeout_s: float | None
    """This page's own timeout, or None for ``scenario.timeout_s``."""


@dataclass(frozen=True, slots=True)
class ScenarioFolder:
    """A loaded scenario."""

    root: Path
    """The folder, resolved: only files inside it are served."""
    title: str
    pages: tuple[ScenarioPage, ...]

    def timeouts_us(self, default_s: float) -> list[int]:
        """Each page's timeout in microseconds, ``default_s`` where a page has none."""
        return [to_us(default_s if p.timeout_s is None else p.timeout_s) for p in self.pages]

    def asset(self, relative: str) -> Path | None:
        """The file a request's path names inside the folder, when it may be served: a page
        or an asset by its suffix, never ``scenario.toml``, a hidden file, or anything
        outside (``..``, links out); None otherwise."""
        root = self.root
        try:
            target = (root / relative).resolve()
            inside = (
                target.is_relative_to(root)
                and target.suffix.lower() in ASSET_SUFFIXES
                and not any(part.startswith(".") for part in target.relative_to(root).parts)
                and target.is_file()
            )
        except (OSError, ValueError):  # a NUL byte, a name too long
            inside = False
        return target if inside else None


def shipped_scenario() -> Path:
    """The folder of the scenario that ships with gazed."""
    return Path(str(resources.files("gazed.scenarios") / SHIPPED))


def load_scenario(path: str | Path) -> ScenarioFolder:
    """Read and check a scenario; a problem is one :class:`ConfigError` line."""
    given = Path(path) if str(path) else shipped_scenario()
    toml_path = given if given.suffix == ".toml" else given / SCENARIO_FILE
    source = str(toml_path)
    try:
        with toml_path.open("rb") as stream:  # the size cap holds before anything is read
            data = parse_toml(stream.read(MAX_TOML_BYTES + 1).decode("utf-8"))
    except OSError as why:
        raise ConfigError(
            f"scenario.path = {str(given)!r}: cannot read {source} ({why.strerror}); a scenario "
            f"is a folder with {SCENARIO_FILE}, or that TOML file"
        ) from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as why:
        raise ConfigError(f"{source}: not valid TOML: {why}") from None
    except TomlLimit as why:
        raise ConfigError(f"{source}: {why}") from None
    root = toml_path.parent.resolve()
    entries = data.get("pages")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{source}: needs [[pages]] entries, one per page, in order")
    title = data.get("title", root.name)
    if not isinstance(title, str):
        raise ConfigError(f"{source}: title must be a string")
    pages = tuple(_page(source, root, i + 1, entry) for i, entry in enumerate(entries))
    return ScenarioFolder(root, title, pages)


def _page(source: str, root: Path, number: int, entry: Any) -> ScenarioPage:
    where = f"{source}: page {number}"
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: must be a [[pages]] table")
    unknown = sorted(set(entry) - PAGE_KEYS)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]}; allowed: {', '.join(sorted(PAGE_KEYS))}"
        )
    say = entry.get("say", "")
    if not isinstance(say, str):
        raise ConfigError(f"{where}: say must be a string (the sentence before the page)")
    file, url = entry.get("file"), entry.get("url")
    if (file is None) == (url is None):
        raise ConfigError(f"{where}: needs exactly one of file (in the folder) or url")
    if url is not None and (
        not isinstance(url, str) or not url.startswith(("http://", "https://"))
    ):
        raise ConfigError(f"{where}: url = {url!r}: must be an http:// or https:// URL")
    if file is not None:
        if not isinstance(file, str) or not file:
            raise ConfigError(f"{where}: file must be a file name inside {root}")
        target = (root / file).resolve()
        if not target.is_relative_to(root):
            raise ConfigError(f"{where}: file = {file!r}: must lie inside {root}")
        if not target.is_file():
            raise ConfigError(f"{where}: file = {file!r}: no such file in {root}")
        file = target.relative_to(root).as_posix()
    timeout = entry.get("timeout_s")
    try:  # the check of every duration in the configuration
        timeout_s = None if timeout is None else duration(timeout)
    except ValueError as why:
        raise ConfigError(f"{where}: timeout_s = {timeout!r}: {why}") from None
    return ScenarioPage(number, say, file, url, timeout_s)

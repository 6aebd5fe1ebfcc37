"""A front end's files (the console's, the tablet's): HTML, JavaScript and CSS in
``static/<front end>/`` beside this module, read once with :mod:`importlib.resources`, and
one convention for what the Python fills in (docs/architecture.md, "The front ends' files"):
``{{name}}``, a value escaped for the file it stands in, and ``{{include name.js}}``, a file
of the same folder in its place. Every page and file is sent with ``Cache-Control: no-store``.
"""

from __future__ import annotations

import html
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from importlib.resources.abc import Traversable
from typing import Final

from aiohttp import web

NO_STORE: Final = {"Cache-Control": "no-store"}
"""Sent with every page and file: a browser left open across a new install of gazed never
runs a stale script."""
CONTENT_TYPES: Final = {".js": "application/javascript", ".css": "text/css"}
"""What a front end serves as a file of its own, by suffix."""
_PLACEHOLDER = re.compile(r"\{\{(?:include ([\w.-]+)|(\w+))\}\}")


def js_string(value: str) -> str:
    """``value`` as the inside of a double-quoted JavaScript string in a ``<script>``:
    JSON's escapes, and ``<``, ``>``, ``&`` as ``\\u00XX``, so that no value can end the
    script."""
    text = json.dumps(value)[1:-1]
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def html_text(value: str) -> str:
    """``value`` as HTML text or the inside of a quoted attribute."""
    return html.escape(value, quote=True)


_ESCAPES: Final[dict[str, Callable[[str], str]]] = {".html": html_text, ".js": js_string}


@dataclass(frozen=True, slots=True)
class Template:
    """A page or a part of one, with the names of its values; :meth:`fill` gives its text."""

    parts: tuple[str | tuple[str, Callable[[str], str]], ...]
    """The text between the values, and each value's name and escape."""
    names: frozenset[str]

    def fill(self, **values: object) -> str:
        """The text with every value in its place, escaped (each one named, none more)."""
        if set(values) != self.names:
            raise ValueError(
                f"a template needs the values {sorted(self.names)}, got {sorted(values)}"
            )
        return "".join(
            part if isinstance(part, str) else part[1](str(values[part[0]])) for part in self.parts
        )


class FrontEnd:
    """The files of ``static/<name>/``: :meth:`template` for its pages, :meth:`asset` for
    the ``assets`` it serves as they lie (read now, by their suffix's content type)."""

    def __init__(
        self, name: str, assets: tuple[str, ...] = (), *, folder: Traversable | None = None
    ) -> None:
        self.name = name
        self._folder = folder or resources.files("gazed.service.web") / "static" / name
        """Where the files lie: ``static/<name>/`` unless ``folder`` says."""
        self._assets = {file: (self._folder / file).read_bytes() for file in assets}

    def template(self, file: str) -> Template:
        """``file`` read and parsed (its includes in place); a misplaced value is a
        ValueError naming the file."""
        parts: list[str | tuple[str, Callable[[str], str]]] = []
        self._parse(file, parts, nested=False)
        return Template(tuple(parts), frozenset(p[0] for p in parts if not isinstance(p, str)))

    def asset(self, file: str) -> web.Response:
        """The answer with ``file``, one of the assets; 404 for any other name."""
        if file not in self._assets:
            raise web.HTTPNotFound(text="no such file\n")
        return web.Response(
            body=self._assets[file],
            content_type=CONTENT_TYPES[_suffix(file)],
            charset="utf-8",
            headers=NO_STORE,
        )

    def _parse(
        self, file: str, parts: list[str | tuple[str, Callable[[str], str]]], *, nested: bool
    ) -> None:
        suffix = _suffix(file)
        escape = _ESCAPES[suffix]
        text = (self._folder / file).read_text(encoding="utf-8")
        at = 0
        for found in _PLACEHOLDER.finditer(text):
            parts.append(text[at : found.start()])
            at = found.end()
            included, name = found.groups()
            if included is not None:
                if nested:
                    raise ValueError(f"static/{self.name}/{file}: an include in an included file")
                self._parse(included, parts, nested=True)
            elif suffix == ".js" and not _in_js_string(text, found.start()):
                raise ValueError(
                    f"static/{self.name}/{file}: {{{{{name}}}}} stands outside a "
                    "double-quoted string, where no escape makes a value safe"
                )
            else:
                parts.append((name, escape))
        parts.append(text[at:])


def _suffix(file: str) -> str:
    return file[file.rfind(".") :]


def _in_js_string(text: str, at: int) -> bool:
    """Whether ``at`` lies inside a double-quoted string of its line (one that is plain: no
    escaped quote before it)."""
    line = text[text.rfind("\n", 0, at) + 1 : at]
    return line.count('"') % 2 == 1 and '\\"' not in line


def html_page(text: str) -> web.Response:
    """The answer with a page of a front end (or a scenario's page): UTF-8 HTML, not stored."""
    return web.Response(text=text, content_type="text/html", charset="utf-8", headers=NO_STORE)

"""The experimenter's console: a live web page on its own listener (``console.listen``).

It serves the page, a WebSocket with the whole picture (:mod:`gazed.service.web.console_view`)
and the camera preview (:mod:`gazed.service.web.console_preview`), and control requests as
JSON, answered by the control socket's :class:`gazed.service.bus.control.Answerer`
(docs/console.md: "What it serves", "How it stays right", "Privacy").
"""

from __future__ import annotations

import asyncio
import json
import os
import secrets
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import structlog
from aiohttp import WSCloseCode, web

from gazed.config import Config
from gazed.errors import ConfigError
from gazed.logs import worth_logging
from gazed.service.bus.control import Answerer
from gazed.service.bus.requests import Refusal, parse_request
from gazed.service.connection_gate import ConnectionGate
from gazed.service.pipeline import FrameResult
from gazed.service.scenario_folder import ScenarioFolder
from gazed.service.web.console_preview import PREVIEW_FPS, Preview, render
from gazed.service.web.console_view import ConsoleView
from gazed.service.web.front_end import NO_STORE, FrontEnd, html_page
from robot_adapters.base import Image
from robot_adapters.secret_file import loose_mode

log = structlog.get_logger("gazed.console")

VIEW_HZ = 10.0
SEND_TIMEOUT_S = 5.0
HEARTBEAT_S = 5.0
"""A console that does not answer a ping within half of this is cut off: a frozen tab whose
messages still fit in the socket's buffers leaves the send timeout nothing to time."""
MAX_CONSOLES = 8
"""Consoles open at once, at most; one more is answered 503."""
MAX_CONNECTIONS = 32
"""Connections to the console's listener at once, at most (its consoles among them): one
more is answered 503 at once (:mod:`gazed.service.connection_gate`)."""
IDLE_TIMEOUT_S = 15.0
"""A connection idle this long, or still sending its request's headers then, is closed."""
BODY_MAX = 4096
COOKIE = "gazed_console"
LOOPBACK_HOSTS: Final = frozenset({"127.0.0.1", "localhost", "::1", "[::1]"})
CSP: Final = (
    "default-src 'self'; img-src 'self' blob: data:; style-src 'self' 'unsafe-inline'; "
    "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)
"""The console's own pages: its own scripts only, and framed by no page (a page on another
local origin framing the console could have a click press its Stop). Inline styles: the
timeline places its ticks with them."""
SCENARIO_CSP: Final = "frame-ancestors 'self'"
"""The scenario's pages, for the thumbnail: framed by the console only. What they load is
their author's."""


@dataclass(eq=False, slots=True)
class _Console:
    """One open console: the newest picture and preview not sent yet."""

    socket: web.WebSocketResponse
    view: str | None = None
    image: bytes | None = None
    ready: asyncio.Event = field(default_factory=asyncio.Event)


class ConsoleServer:
    """Serves the console; :meth:`serve` (a task of the daemon's TaskGroup) sends the
    pictures, :meth:`on_frame` is the pipeline's preview tap."""

    def __init__(
        self,
        view: ConsoleView,
        answerer: Answerer,
        scenario: ScenarioFolder,
        *,
        token: str | None = None,
        preview: bool = True,
        signs: tuple[int, int] = (1, 1),
        hello: dict[str, Any] | None = None,
    ) -> None:
        self.view = view
        self._answerer = answerer
        self._scenario = scenario
        self._token = token
        self._preview = Preview() if preview else None
        self._signs = signs
        self._hello = {"kind": "hello", "geometry": view.geometry, "preview": preview}
        self._hello.update(hello or {})
        self._consoles: set[_Console] = set()
        self._hosts: set[str] = set()
        self.gate = ConnectionGate(
            "console", max_connections=MAX_CONNECTIONS, idle_timeout_s=IDLE_TIMEOUT_S
        )
        """The cap on connections, the idle and header timeout."""
        self.url = ""
        self._files = FrontEnd("console", assets=("console.js", "console.css"))
        self._page = self._files.template("console.html")
        app = web.Application(client_max_size=BODY_MAX, middlewares=[self._guard])
        app.add_routes(
            [
                web.get("/", self._root),
                web.get("/console", self._console),
                web.get("/console/ws", self._socket),
                web.post("/console/api", self._api),
                web.get("/console/static/{name}", self._file),
                web.get("/console/scenario/{key}/{path:.+}", self._scenario_file),
            ]
        )
        app.on_shutdown.append(self._close_sockets)
        app.on_response_prepare.append(_framing)
        self._app = app

    @classmethod
    def from_config(
        cls, config: Config, view: ConsoleView, answerer: Answerer, scenario: ScenarioFolder
    ) -> ConsoleServer:
        """The console of ``[console]``; a listen address other than loopback without a
        token file, or a token file that cannot be read, is one ConfigError line."""
        console = config.console
        host = console.listen.rpartition(":")[0]
        token = read_token(console.token_file) if console.token_file else None
        if token is None and not is_loopback(host):
            raise ConfigError(
                f"console.listen = {console.listen!r}: the console shows biometric data and "
                "controls the study; an address other than loopback needs console.token_file "
                "(docs/console.md)"
            )
        return cls(
            view,
            answerer,
            scenario,
            token=token,
            preview=console.preview,
            signs=(config.gaze.yaw_sign, config.gaze.pitch_sign),
            hello={"participant": config.scenario.participant, "condition": config.scenario.mode},
        )

    @property
    def consoles(self) -> int:
        """How many consoles are open."""
        return len(self._consoles)

    # --- life -------------------------------------------------------------------------

    async def start(self, listen: str) -> str:
        """Bind ``host:port``; returns the console's URL."""
        host, _, port = listen.rpartition(":")
        try:
            listener = await self.gate.start(self._app, host, int(port), "console.listen")
        except ConfigError as why:
            raise ConfigError(f"{why}; set another port, or console.enabled = false") from None
        bound = listener.sockets[0].getsockname()[1]
        self._hosts = {f"{name}:{bound}" for name in {*LOOPBACK_HOSTS, host}}
        # bandit B104: this names the wildcard to print a reachable URL; it binds nothing.
        shown = host.strip("[]")
        shown = "127.0.0.1" if shown in {"0.0.0.0", "::", ""} else shown  # nosec B104
        if ":" in shown:  # IPv6
            shown = f"[{shown}]"
        self.url = f"http://{shown}:{bound}/console"
        return self.url

    async def close(self) -> None:
        """Close the open consoles and the listener."""
        await self.gate.close()

    async def _close_sockets(self, app: web.Application) -> None:
        for console in list(self._consoles):
            await console.socket.close(code=WSCloseCode.GOING_AWAY, message=b"gazed stops")

    async def serve(self) -> None:
        """Send every open console the picture :data:`VIEW_HZ` times a second and the
        preview at most :data:`PREVIEW_FPS` times; nothing is built while none is open."""
        ticks_per_preview = max(1, round(VIEW_HZ / PREVIEW_FPS))
        tick = failures = 0
        while True:
            await asyncio.sleep(1.0 / VIEW_HZ)
            if not self._consoles:
                continue
            tick += 1
            try:
                text = json.dumps({"kind": "view", **self.view.view(len(self._consoles))})
                for console in self._consoles:
                    console.view = text
                    console.ready.set()
                if self._preview is not None and tick % ticks_per_preview == 0:
                    await self._send_preview(self._preview)
            except Exception:  # the console must never end the service: a stage's rule
                failures += 1
                if worth_logging(failures):  # the 1st, 2nd, 4th...: not ten lines a second
                    log.exception("the console's picture could not be made", failures=failures)

    async def _send_preview(self, preview: Preview) -> None:
        newest = preview.take()
        if newest is None:
            return
        jpeg = await asyncio.to_thread(render, *newest, self._signs)
        for console in self._consoles:
            console.image = jpeg
            console.ready.set()

    def on_frame(self, result: FrameResult, image: Image) -> None:
        """The pipeline's tap: the newest frame, for the preview (only while one is open)."""
        if self._preview is not None and self._consoles:
            self._preview.offer(image, result.estimate)

    # --- who may ----------------------------------------------------------------------

    @web.middleware
    async def _guard(
        self, request: web.Request, handler: Callable[[web.Request], Any]
    ) -> web.StreamResponse:
        """403 unless the request is this console's own (see the module's docstring)."""
        token = self._token
        if token is None:
            if request.host not in self._hosts:
                raise web.HTTPForbidden(text="the console answers on its loopback address only\n")
        elif not self._scenario_keyed(request):  # the thumbnail's frame has its key
            given = (
                request.query.get("token")
                or request.headers.get("X-Gazed-Token")
                or request.cookies.get(COOKIE)
                or ""
            )
            if not secrets.compare_digest(given.encode(), token.encode()):
                raise web.HTTPForbidden(
                    text="this console needs its token: open /console?token=... with the "
                    "token of console.token_file\n"
                )
        # What another site's page could use: a request that acts, or the live socket. A
        # GET of the page or its files gives that page nothing it could read (the same-origin
        # rule), and the thumbnail's sandboxed frame fetches its page's files as "null".
        acts = request.method != "GET" or request.path == "/console/ws"
        origin = request.headers.get("Origin")
        if acts and origin is not None and origin != f"{request.scheme}://{request.host}":
            raise web.HTTPForbidden(text="a foreign origin\n")
        response: web.StreamResponse = await handler(request)
        return response

    def _scenario_keyed(self, request: web.Request) -> bool:
        """Whether the request is under ``/console/scenario/<the scenario key>/``."""
        key = request.match_info.get("key")
        return key is not None and secrets.compare_digest(
            key.encode(), self.view.scenario_key.encode()
        )

    # --- handlers ---------------------------------------------------------------------

    async def _root(self, request: web.Request) -> web.Response:
        raise web.HTTPFound("/console")

    async def _console(self, request: web.Request) -> web.Response:
        if self._token is not None and "token" in request.query:
            # Kept as a cookie, the token leaves the address bar (and the history).
            found = web.HTTPSeeOther("/console")
            found.set_cookie(COOKIE, self._token, httponly=True, samesite="Strict", path="/")
            raise found
        return html_page(self._page.fill())

    async def _file(self, request: web.Request) -> web.Response:
        return self._files.asset(request.match_info["name"])

    async def _scenario_file(self, request: web.Request) -> web.FileResponse:
        target = self._scenario.asset(request.match_info["path"])
        if target is None or not self._scenario_keyed(request):
            raise web.HTTPNotFound(text="not a page or asset of this scenario\n")
        return web.FileResponse(target, headers=NO_STORE)

    async def _api(self, request: web.Request) -> web.Response:
        if request.content_type != "application/json":
            raise web.HTTPUnsupportedMediaType(text="a request is JSON (application/json)\n")
        try:
            async with asyncio.timeout(SEND_TIMEOUT_S):  # a body sent byte by byte
                body = await request.json()
        except TimeoutError:
            raise web.HTTPRequestTimeout(text="the request's body came too slowly\n") from None
        except LookupError:  # aiohttp decodes the body by its charset, whatever it names
            charset = repr(request.charset)
            charset = charset if len(charset) <= 40 else charset[:37] + "..."
            raise web.HTTPUnsupportedMediaType(
                text=f"charset = {charset} is not an encoding: a request is JSON in UTF-8 "
                "(application/json, or application/json; charset=utf-8)\n"
            ) from None
        except (ValueError, RecursionError):  # RecursionError: nested past the parser's depth
            return web.json_response(
                {"ok": False, "error": "a request is a JSON object"}, status=400
            )
        if not isinstance(body, dict):
            return web.json_response(
                {"ok": False, "error": "a request is a JSON object with its cmd"}, status=400
            )
        parsed = parse_request(body)  # JSON can carry "\ud800": refused there too
        if isinstance(parsed, Refusal) and parsed.command is None:
            # Not UTF-8, or no command of ours: the client's error, 400. A command's bad
            # field is answered as the control socket answers it (after its pace).
            return web.json_response({"ok": False, "error": parsed.reason}, status=400)
        return web.json_response(await self._answerer.reply(parsed), headers=NO_STORE)

    async def _socket(self, request: web.Request) -> web.WebSocketResponse:
        if len(self._consoles) >= MAX_CONSOLES:
            raise web.HTTPServiceUnavailable(text=f"{MAX_CONSOLES} consoles are open already\n")
        # No compression: the previews are JPEG already, and deflating every picture costs
        # the daemon more than the bytes it saves on loopback.
        socket = web.WebSocketResponse(heartbeat=HEARTBEAT_S, max_msg_size=BODY_MAX, compress=False)
        await socket.prepare(request)
        console = _Console(socket, view=json.dumps(self._hello))
        console.ready.set()
        self._consoles.add(console)
        try:
            async with asyncio.TaskGroup() as tasks:
                writer = tasks.create_task(self._write(socket, console, request))
                async for _ in socket:  # the page sends nothing; aiohttp answers pings
                    pass
                writer.cancel()
        finally:
            self._consoles.discard(console)
        if socket.close_code == WSCloseCode.ABNORMAL_CLOSURE:  # no answer to the heartbeat
            log.warning("a console stopped answering: its connection is closed")
        return socket

    async def _write(
        self, socket: web.WebSocketResponse, console: _Console, request: web.Request
    ) -> None:
        """Send the console what is newest whenever there is something; a console that
        takes more than :data:`SEND_TIMEOUT_S` to take it is cut off."""
        while not socket.closed:
            await console.ready.wait()
            console.ready.clear()
            view, image = console.view, console.image
            console.view = console.image = None
            try:
                async with asyncio.timeout(SEND_TIMEOUT_S):
                    if view is not None:
                        await socket.send_str(view)
                    if image is not None:
                        await socket.send_bytes(image)
            except TimeoutError:
                log.warning("a console stopped reading: its connection is closed")
                if request.transport is not None:
                    request.transport.abort()
                return
            except (ConnectionError, RuntimeError):  # it went away meanwhile
                return


async def _framing(request: web.Request, response: web.StreamResponse) -> None:
    """Every answer, refusals included, says who may frame it (clickjacking)."""
    scenario = request.path.startswith("/console/scenario/")
    response.headers["Content-Security-Policy"] = SCENARIO_CSP if scenario else CSP
    response.headers["X-Frame-Options"] = "SAMEORIGIN" if scenario else "DENY"


def is_loopback(host: str) -> bool:
    """Whether a listen host is reachable from this machine only."""
    return host in LOOPBACK_HOSTS or host.startswith("127.")


def read_token(path: str) -> str:
    """The token in ``console.token_file`` (its first line); one ConfigError line when it
    cannot be read, group or others may read or write it, or it is shorter than 16
    characters."""
    try:
        with Path(path).open(encoding="utf-8") as file:
            loose = loose_mode("console.token_file", path, os.fstat(file.fileno()).st_mode)
            text = file.read()
    except (OSError, UnicodeDecodeError) as why:
        raise ConfigError(f"console.token_file = {path!r}: cannot be read ({why})") from None
    if loose is not None:
        raise ConfigError(loose)
    token = text.strip().splitlines()[0].strip() if text.strip() else ""
    if len(token) < 16:
        raise ConfigError(
            f"console.token_file = {path!r}: the token must be at least 16 characters "
            "(make one with: python3 -c 'import secrets; print(secrets.token_urlsafe(24))')"
        )
    return token

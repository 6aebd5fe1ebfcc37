"""The tablet's pages over HTTP (aiohttp): the scenario's pages, ``/tablet``, the button.

Every URL carries a key in its first path segment: the session's, made anew as each session
starts (:meth:`PageServer.new_token`), or the screen's, made once at start-up, which opens
``/tablet`` and what it shows. A request without a valid key gets 403 and changes nothing
(docs/security.md, "Page server (the tablet)": the URLs, the keys, the clients, the limits).
"""

from __future__ import annotations

import asyncio
import secrets
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Final
from urllib.parse import quote, urlsplit

import structlog
from aiohttp import web

from gazed.config import Config
from gazed.errors import ConfigError
from gazed.logs import worth_logging
from gazed.service.connection_gate import ConnectionGate
from gazed.service.robot import described
from gazed.service.scenario_folder import ScenarioFolder, ScenarioPage
from gazed.service.web.front_end import NO_STORE, FrontEnd, html_page
from gazed.service.web.tablet_clients import LOOPBACK, Clients, allowed_clients

log = structlog.get_logger("gazed.pages")

TARGET_PATH = "/calibration/target"
LOOK_PATH = "/calibration/look"
"""The calibration check's instruction while its dot is not on screen."""
CHECK_PATH = "/check"
"""``gazed check`` asks the tablet to load this, and waits for the request to arrive."""
TOKEN_BYTES = 24
"""The keys' randomness: 192 bits."""
PRESS_BODY_MAX = 1024
"""The most bytes a request's body may have (a press is ``page=K``)."""


@dataclass(frozen=True, slots=True)
class TabletState:
    """What the tablet should show now."""

    session: str
    page: int
    """The page on screen, 0 before the first; during a transition the page that just
    advanced stays, as it does on Pepper's tablet until the next ``showWebview``."""
    button: bool
    """Whether the page has the button (``button`` mode)."""
    target: bool = False
    """Whether the calibration check's target is on screen (between sessions)."""
    check: str = ""
    """The calibration check's instruction while it runs (between sessions), else empty."""


class PageServer:
    """Serves one scenario; ``state()`` says what is on screen, ``press(page)`` is the button
    (it returns whether the press advanced the page)."""

    def __init__(
        self,
        scenario: ScenarioFolder,
        *,
        state: Callable[[], TabletState],
        press: Callable[[int], bool],
        allow: Iterable[str] = LOOPBACK,
        max_connections: int = 64,
        idle_timeout_s: float = 15.0,
        screen_presses: bool = True,
    ) -> None:
        self.scenario = scenario
        self._screen_presses = screen_presses
        self._state = state
        self._press = press
        self._clients = Clients(allow)
        self._idle_timeout_s = idle_timeout_s
        self.gate = ConnectionGate(
            "pages",
            max_connections=max_connections,
            idle_timeout_s=idle_timeout_s,
            refuses=self._foreign,
        )
        """The cap on connections, the clients served, the idle and header timeout."""
        self.base_url = ""
        self._origin = ""
        self._token = secrets.token_urlsafe(TOKEN_BYTES)
        self._screen_token = secrets.token_urlsafe(TOKEN_BYTES)
        self._pressed: set[tuple[str, int]] = set()
        """(session, page) of every press that counted."""
        self.refused_presses = 0
        """Presses answered 409: not in button mode, not the page on screen, or again."""
        self.refused_requests = 0
        """Requests and connections answered 403: no valid key, a foreign origin, or a
        client not in ``pages.allow``."""
        self.checked_by: list[str] = []
        """The addresses :data:`CHECK_PATH` was loaded from (``gazed check``)."""
        self._checked = asyncio.Event()
        files = FrontEnd("tablet")
        self._pages = {
            name: files.template(f"{name}.html")
            for name in ("tablet", "target", "look", "check", "wrap", "button")
        }
        app = web.Application(client_max_size=PRESS_BODY_MAX)
        app.add_routes(
            [
                web.get("/{key}/tablet", self._tablet),
                web.get("/{key}/state", self._state_json),
                web.get("/{key}/scenario/{path:.+}", self._file),
                web.get("/{key}/wrap/{page:\\d+}", self._wrap),
                web.get("/{key}" + TARGET_PATH, self._target),
                web.get("/{key}" + LOOK_PATH, self._look),
                web.get("/{key}" + CHECK_PATH, self._check),
                web.post("/{key}/button", self._button),
                # Anything else, a keyless /state or /button included: refused alike.
                web.route("*", "/{tail:.*}", self._unknown),
            ]
        )
        app.on_response_prepare.append(_framing)
        self._app = app

    @classmethod
    def from_config(
        cls,
        config: Config,
        scenario: ScenarioFolder,
        *,
        state: Callable[[], TabletState],
        press: Callable[[int], bool],
    ) -> PageServer:
        """A page server with the ``[pages]`` settings (and the robot's address)."""
        pages = config.pages
        return cls(
            scenario,
            state=state,
            press=press,
            allow=allowed_clients(config),
            max_connections=pages.max_connections,
            idle_timeout_s=pages.idle_timeout_s,
            # With a tablet the participant presses on the robot's; /tablet is a mirror.
            screen_presses=not described(config).tablet,
        )

    async def start(self, listen: str, public_url: str = "") -> str:
        """Bind ``host:port``; returns the base URL the tablet loads pages from."""
        host, _, port = listen.rpartition(":")
        await self._clients.resolve()
        try:
            listener = await self.gate.start(self._app, host, int(port), "pages.listen")
        except ConfigError as why:  # as the console's: the key to change
            raise ConfigError(f"{why}; set another port in pages.listen") from None
        bound_host, bound_port = listener.sockets[0].getsockname()[:2]
        if public_url:
            self.base_url = public_url
        else:
            # bandit B104: it detects a wildcard bind, it binds none.
            if bound_host in {"0.0.0.0", "::"}:  # nosec B104
                log.warning(
                    "pages.listen binds every address: set pages.public_url to the address "
                    "the robot's tablet reaches",
                    listen=listen,
                )
                bound_host = "127.0.0.1"
            if ":" in bound_host:  # IPv6
                bound_host = f"[{bound_host}]"
            self.base_url = f"http://{bound_host}:{bound_port}"
        parts = urlsplit(self.base_url)
        self._origin = f"{parts.scheme}://{parts.netloc}"
        log.info("tablet pages", tablet=self.tablet_url(), allow=self.allowed)
        return self.base_url

    async def close(self) -> None:
        """Stop serving."""
        self._clients.close()
        await self.gate.close()

    @property
    def allowed(self) -> list[str]:
        """The clients served, as configured (names as written)."""
        return [str(n) for n in self._clients.networks] + self._clients.names

    @property
    def open_connections(self) -> int:
        """The connections open now."""
        return self.gate.open_connections

    @property
    def refused_connections(self) -> int:
        """Connections closed at once (503) because ``pages.max_connections`` were open."""
        return self.gate.refused_connections

    def new_token(self) -> None:
        """A new session's key: the URLs given before stop working."""
        self._token = secrets.token_urlsafe(TOKEN_BYTES)

    def page_url(self, page: ScenarioPage, *, button: bool, key: str | None = None) -> str:
        """The URL the robot's tablet is sent to for ``page`` (under ``key``: the session's
        unless said)."""
        keyed = self._keyed if key is None else f"{self.base_url}/{key}"
        if page.file is not None:
            return f"{keyed}/scenario/{quote(page.file)}?page={page.number}"
        assert page.url is not None
        return f"{keyed}/wrap/{page.number}" if button else page.url

    def recorded_url(self, url: str) -> str:
        """``url`` as a recording keeps it: the session's key, of no use once the session
        ends and of no one's business, is written as ``{key}``."""
        return url.replace(f"/{self._token}/", "/{key}/", 1)

    def check_url(self) -> str:
        """The URL of ``gazed check``'s page (:meth:`wait_checked` sees it loaded)."""
        return f"{self._keyed}{CHECK_PATH}"

    async def wait_checked(self, timeout_s: float) -> bool:
        """Whether :meth:`check_url` was loaded, from an allowed client, within
        ``timeout_s``."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._checked.wait()
        except TimeoutError:
            return False
        return True

    def target_url(self) -> str:
        """The URL of the calibration check's target."""
        return f"{self._keyed}{TARGET_PATH}"

    def tablet_url(self) -> str:
        """The URL of ``/tablet``, with the screen's key (for the daemon's life)."""
        return f"{self.base_url}/{self._screen_token}/tablet"

    @property
    def _keyed(self) -> str:
        return f"{self.base_url}/{self._token}"

    # --- the gate ---------------------------------------------------------------------

    def _foreign(self, peer: object) -> str | None:
        """Why a new connection from ``peer`` is refused (a 403's reason), None to serve it."""
        if self._clients.allows(peer):
            return None
        self._refused("a client not in pages.allow", client=str(peer))
        return "not an allowed client"

    def _refused(self, why: str, **fields: Any) -> None:
        self.refused_requests += 1
        if worth_logging(self.refused_requests):
            log.warning("page request refused", why=why, refused=self.refused_requests, **fields)

    def _guard(self, request: web.Request, *, screen: bool = False) -> str:
        """403 unless the request has a valid key (the screen's too, with ``screen``) and
        comes from no foreign origin; returns the key."""
        key = request.match_info["key"]
        valid = secrets.compare_digest(key, self._token) or (
            screen and secrets.compare_digest(key, self._screen_token)
        )
        if not valid:
            self._refused("no valid key", path=request.path[:80])
            raise web.HTTPForbidden(text="forbidden\n")
        origin = request.headers.get("Origin")
        fetch_site = request.headers.get("Sec-Fetch-Site", "same-origin")
        own = {self._origin, f"{request.scheme}://{request.host}"}
        if (origin is not None and origin not in own) or fetch_site not in {
            "same-origin",
            "none",
        }:
            self._refused("a foreign origin", origin=str(origin)[:80])
            raise web.HTTPForbidden(text="foreign origin\n")
        return key

    def _button_key(self, key: str) -> str | None:
        """The key a page asked for under ``key`` posts its press with: the same, unless
        the screen's key may not press (None: no button)."""
        if key == self._token or self._screen_presses:
            return key
        return None

    # --- handlers ---------------------------------------------------------------------

    async def _unknown(self, request: web.Request) -> web.Response:
        self._refused("no valid key", path=request.path[:80])
        raise web.HTTPForbidden(text="forbidden\n")

    async def _state_json(self, request: web.Request) -> web.Response:
        # Under the key it was asked with: the screen's key never learns the session's.
        key = self._guard(request, screen=True)
        state = self._state()
        url = ""
        button = state.button and self._button_key(key) is not None
        if state.target:
            url = f"{self.base_url}/{key}{TARGET_PATH}"
        elif state.check:
            url = f"{self.base_url}/{key}{LOOK_PATH}"
        elif 1 <= state.page <= len(self.scenario.pages):
            url = self.page_url(self.scenario.pages[state.page - 1], button=button, key=key)
        body = {"page": state.page, "url": url.removeprefix(self.base_url), "button": state.button}
        return web.json_response(body, headers=NO_STORE)

    async def _check(self, request: web.Request) -> web.Response:
        self._guard(request)
        self.checked_by.append(str(request.remote))
        self._checked.set()
        return html_page(self._pages["check"].fill())

    async def _tablet(self, request: web.Request) -> web.Response:
        key = self._guard(request, screen=True)
        return html_page(self._pages["tablet"].fill(key=key))

    async def _file(self, request: web.Request) -> web.StreamResponse:
        key = self._guard(request, screen=True)
        target = self.scenario.asset(request.match_info["path"])
        if target is None:
            raise web.HTTPNotFound(text="not a page or asset of this scenario\n")
        if target.suffix.lower() not in {".html", ".htm"}:
            return web.FileResponse(target, headers=NO_STORE)
        text = target.read_text(encoding="utf-8", errors="replace")
        page = request.query.get("page", "")
        pressing = self._button_key(key)
        if _is_number(page) and self._state().button and pressing is not None:
            text = self._with_button(text, int(page), pressing)
        return html_page(text)

    async def _wrap(self, request: web.Request) -> web.Response:
        key = self._guard(request, screen=True)
        number = int(request.match_info["page"])
        pages = self.scenario.pages
        if not 1 <= number <= len(pages) or pages[number - 1].url is None:
            raise web.HTTPNotFound(text="no such URL page\n")
        body = self._pages["wrap"].fill(url=pages[number - 1].url or "")
        pressing = self._button_key(key)
        if self._state().button and pressing is not None:
            body = self._with_button(body, number, pressing)
        return html_page(body)

    async def _target(self, request: web.Request) -> web.Response:
        self._guard(request, screen=True)
        return html_page(self._pages["target"].fill(say=self._state().check))

    async def _look(self, request: web.Request) -> web.Response:
        self._guard(request, screen=True)
        return html_page(self._pages["look"].fill(say=self._state().check))

    def _with_button(self, text: str, page: int, key: str) -> str:
        """Page ``page``'s HTML with the button before its ``</body>`` (at its end without
        one), posting to ``/<key>/button``. The button is fixed at the bottom, and the body
        keeps its height free at the page's end, so the last line can always be scrolled
        clear of it."""
        button = self._pages["button"].fill(key=key, page=page)
        at = text.lower().rfind("</body>")
        return text + button if at < 0 else text[:at] + button + text[at:]

    async def _button(self, request: web.Request) -> web.Response:
        if self._button_key(self._guard(request, screen=True)) is None:
            self._refused("a press with the screen's key, where the robot's tablet presses")
            raise web.HTTPForbidden(text="forbidden\n")
        try:
            async with asyncio.timeout(self._idle_timeout_s):  # a body sent byte by byte
                form = await request.post()
        except TimeoutError:
            raise web.HTTPRequestTimeout(text="the request's body came too slowly\n") from None
        page = str(form.get("page", ""))
        if not _is_number(page):
            return web.json_response({"ok": False, "error": "page=K expected"}, status=400)
        number = int(page)
        state = self._state()
        why = None
        if not state.button:
            why = "not in button mode"
        elif number != state.page:
            why = f"page {number} is not on screen"
        elif (state.session, number) in self._pressed:
            why = f"page {number} was pressed already"
        elif not self._press(number):
            why = f"page {number} is not waiting for its press"
        if why is not None:
            self.refused_presses += 1
            log.warning(
                "press refused", why=why, session=state.session, refused=self.refused_presses
            )
            return web.json_response({"ok": False, "error": why}, status=409)
        self._pressed = {p for p in self._pressed if p[0] == state.session}
        self._pressed.add((state.session, number))
        return web.json_response({"ok": True})


FRAMING: Final = {
    "Content-Security-Policy": "frame-ancestors 'self'",
    "X-Frame-Options": "SAMEORIGIN",
}
"""Who may frame a page: the page server's own ``/tablet`` only, never a page elsewhere (a
click on a framed page could press its button)."""


async def _framing(request: web.Request, response: web.StreamResponse) -> None:
    response.headers.update(FRAMING)


def _is_number(text: str) -> bool:
    return text.isascii() and text.isdigit() and len(text) < 10

"""The tablet's pages over HTTP (aiohttp): the scenario's files, ``/tablet``, the button.

- ``/scenario/<file>``: files inside the scenario folder, nothing outside it. An HTML page
  asked for with ``?page=K`` in ``button`` mode gets the button (a ``<div id=
  "gazed-button">`` before ``</body>``) that posts ``page=K`` to ``/button``.
- ``/wrap/<K>``: page K when it is a URL, in a frame, with the button in ``button`` mode.
- ``/tablet``: follows the current page live (webcam mode: a browser window under the
  camera); ``/state`` is what it polls.
- ``/calibration/target``: the calibration check's target, a dot in the middle of the
  tablet (docs/calibration.md).
- ``POST /button``: the one button mechanism, on Pepper and in webcam mode alike.

The pages' JavaScript is plain ES5 with XMLHttpRequest: Pepper 1.8's tablet runs an old
Android WebView.
"""

from __future__ import annotations

import html
import json
from collections.abc import Callable
from dataclasses import dataclass
from urllib.parse import quote

import structlog
from aiohttp import web

from gazed.errors import ConfigError
from gazed.service.scenario_folder import ScenarioFolder, ScenarioPage

log = structlog.get_logger("gazed.pages")

STATE_POLL_MS = 250
TARGET_PATH = "/calibration/target"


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


class PageServer:
    """Serves one scenario; ``state()`` says what is on screen, ``press(page)`` is the button."""

    def __init__(
        self,
        scenario: ScenarioFolder,
        *,
        state: Callable[[], TabletState],
        press: Callable[[int], bool],
    ) -> None:
        self.scenario = scenario
        self._state = state
        self._press = press
        self._runner: web.AppRunner | None = None
        self.base_url = ""
        app = web.Application()
        app.add_routes(
            [
                web.get("/", self._index),
                web.get("/tablet", self._tablet),
                web.get("/state", self._state_json),
                web.get("/scenario/{path:.+}", self._file),
                web.get("/wrap/{page:\\d+}", self._wrap),
                web.get(TARGET_PATH, self._target),
                web.post("/button", self._button),
            ]
        )
        self._app = app

    async def start(self, listen: str, public_url: str = "") -> str:
        """Bind ``host:port``; returns the base URL the tablet loads pages from."""
        host, _, port = listen.rpartition(":")
        runner = web.AppRunner(self._app, access_log=None, handle_signals=False)
        await runner.setup()
        site = web.TCPSite(runner, host.strip("[]"), int(port), reuse_address=True)
        try:
            await site.start()
        except OSError as why:
            await runner.cleanup()
            raise ConfigError(f"pages.listen = {listen!r}: cannot bind ({why.strerror})") from None
        self._runner = runner
        bound_host, bound_port = runner.addresses[0][:2]
        if public_url:
            self.base_url = public_url
        else:
            if bound_host in {"0.0.0.0", "::"}:
                log.warning(
                    "pages.listen binds every address: set pages.public_url to the address "
                    "the robot's tablet reaches",
                    listen=listen,
                )
                bound_host = "127.0.0.1"
            if ":" in bound_host:  # IPv6
                bound_host = f"[{bound_host}]"
            self.base_url = f"http://{bound_host}:{bound_port}"
        return self.base_url

    async def close(self) -> None:
        """Stop serving."""
        runner, self._runner = self._runner, None
        if runner is not None:
            await runner.cleanup()

    def page_url(self, page: ScenarioPage, *, button: bool) -> str:
        """The URL the robot's tablet is sent to for ``page``."""
        if page.file is not None:
            return f"{self.base_url}/scenario/{quote(page.file)}?page={page.number}"
        assert page.url is not None
        return f"{self.base_url}/wrap/{page.number}" if button else page.url

    def target_url(self) -> str:
        """The URL of the calibration check's target."""
        return f"{self.base_url}{TARGET_PATH}"

    # --- handlers ---------------------------------------------------------------

    async def _index(self, request: web.Request) -> web.StreamResponse:
        raise web.HTTPFound("/tablet")

    async def _state_json(self, request: web.Request) -> web.Response:
        state = self._state()
        url = ""
        if state.target:
            url = TARGET_PATH
        elif 1 <= state.page <= len(self.scenario.pages):
            url = self.page_url(self.scenario.pages[state.page - 1], button=state.button)
            url = url.removeprefix(self.base_url)
        body = {"session": state.session, "page": state.page, "url": url, "button": state.button}
        return web.json_response(body, headers={"Cache-Control": "no-store"})

    async def _tablet(self, request: web.Request) -> web.Response:
        return web.Response(text=_TABLET, content_type="text/html", charset="utf-8")

    async def _file(self, request: web.Request) -> web.StreamResponse:
        root = self.scenario.root
        try:
            target = (root / request.match_info["path"]).resolve()
            inside = target.is_relative_to(root) and target.is_file()
        except (OSError, ValueError):  # a NUL byte, a name too long
            inside = False
        if not inside:
            raise web.HTTPNotFound(text="not a file of this scenario\n")
        if target.suffix.lower() not in {".html", ".htm"}:
            return web.FileResponse(target, headers={"Cache-Control": "no-store"})
        text = target.read_text(encoding="utf-8", errors="replace")
        page = request.query.get("page", "")
        if _is_number(page) and self._state().button:
            text = _with_button(text, int(page))
        return web.Response(
            text=text,
            content_type="text/html",
            charset="utf-8",
            headers={"Cache-Control": "no-store"},
        )

    async def _wrap(self, request: web.Request) -> web.Response:
        number = int(request.match_info["page"])
        pages = self.scenario.pages
        if not 1 <= number <= len(pages) or pages[number - 1].url is None:
            raise web.HTTPNotFound(text="no such URL page\n")
        url = html.escape(pages[number - 1].url or "", quote=True)
        body = (
            "<!DOCTYPE html><html><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=1280, height=800'>"
            "<style>html,body{margin:0;height:100%;overflow:hidden}"
            "iframe{border:0;width:100%;height:100%}</style></head>"
            f'<body><iframe src="{url}"></iframe></body></html>'
        )
        if self._state().button:
            body = _with_button(body, number)
        return web.Response(text=body, content_type="text/html", charset="utf-8")

    async def _target(self, request: web.Request) -> web.Response:
        return web.Response(
            text=_TARGET,
            content_type="text/html",
            charset="utf-8",
            headers={"Cache-Control": "no-store"},
        )

    async def _button(self, request: web.Request) -> web.Response:
        form = await request.post()
        page = str(form.get("page", ""))
        if not _is_number(page):
            return web.json_response({"ok": False, "error": "page=K expected"}, status=400)
        accepted = self._press(int(page))
        return web.json_response({"ok": accepted})


def _is_number(text: str) -> bool:
    return text.isascii() and text.isdigit() and len(text) < 10


_BUTTON = """<div id="gazed-button" style="position:fixed;left:0;right:0;bottom:0;height:110px;\
text-align:center;z-index:1000">\
<button type="button" onclick="gazedPress()" style="font-size:40px;padding:14px 80px;\
border-radius:12px;border:0;background:#1f6feb;color:#fff">Done</button></div>
<script>
function gazedPress() {
  var box = document.getElementById("gazed-button");
  box.style.visibility = "hidden";
  var r = new XMLHttpRequest();
  r.open("POST", "/button", true);
  r.setRequestHeader("Content-Type", "application/x-www-form-urlencoded");
  r.send("page=__PAGE__");
}
</script>
"""


def _with_button(text: str, page: int) -> str:
    snippet = _BUTTON.replace("__PAGE__", str(page))
    at = text.lower().rfind("</body>")
    return text + snippet if at < 0 else text[:at] + snippet + text[at:]


# The dot sits in the middle of the screen, where the tablet AOI's centre is meant to be.
_TARGET = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>gazed calibration target</title>
<meta name="viewport" content="width=1280, height=800">
<style>html,body{margin:0;height:100%;overflow:hidden;background:#fff}
#dot{position:absolute;left:50%;top:50%;width:64px;height:64px;margin:-32px 0 0 -32px;
border-radius:50%;background:#d1242f}
#dot div{position:absolute;left:24px;top:24px;width:16px;height:16px;border-radius:50%;
background:#fff}</style></head>
<body><div id="dot"><div></div></div></body></html>
"""

_TABLET = (
    """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>gazed tablet</title>
<meta name="viewport" content="width=1280, height=800">
<style>html,body{margin:0;height:100%;overflow:hidden;background:#fff}
iframe{border:0;width:100%;height:100%;display:block}</style></head>
<body><iframe id="page" src="about:blank"></iframe>
<script>
var shown = "";
function poll() {
  var r = new XMLHttpRequest();
  r.open("GET", "/state", true);
  r.onreadystatechange = function () {
    if (r.readyState !== 4) { return; }
    if (r.status === 200) {
      var state = JSON.parse(r.responseText);
      var want = state.url ? state.url : "about:blank";
      if (want !== shown) {
        document.getElementById("page").src = want;
        shown = want;
      }
    }
    setTimeout(poll, __POLL__);
  };
  r.send();
}
poll();
</script></body></html>
"""
).replace("__POLL__", json.dumps(STATE_POLL_MS))

"""The HTML gazed writes itself for the tablet (ES5 for Pepper 1.8's old WebView): the
button added to a page in ``button`` mode, the calibration check's target, and
``/tablet``, which follows the session; :mod:`gazed.service.web.tablet` serves them."""

from __future__ import annotations

import json

STATE_POLL_MS = 250


BUTTON_HTML = """<div id="gazed-button" style="position:fixed;left:0;right:0;bottom:0;height:110px;\
text-align:center;z-index:1000">\
<button type="button" onclick="gazedPress()" style="font-size:40px;padding:14px 80px;\
border-radius:12px;border:0;background:#1f6feb;color:#fff">Done</button></div>
<script>
function gazedPress() {
  var box = document.getElementById("gazed-button");
  box.style.visibility = "hidden";
  var r = new XMLHttpRequest();
  r.open("POST", "/__KEY__/button", true);
  r.setRequestHeader("Content-Type", "application/x-www-form-urlencoded");
  // A press that got no answer (the network, or the server failed) comes back, to be
  // pressed again; one that was answered, counted or refused for good, stays gone.
  r.onreadystatechange = function () {
    if (r.readyState === 4 && (r.status === 0 || r.status >= 500)) {
      box.style.visibility = "visible";
    }
  };
  r.send("page=__PAGE__");
}
</script>
"""


def with_button(text: str, page: int, token: str) -> str:
    """Page ``page``'s HTML with the button before its ``</body>`` (at its end without
    one), posting to the session's keyed ``/button``."""
    snippet = BUTTON_HTML.replace("__PAGE__", str(page)).replace("__KEY__", token)
    at = text.lower().rfind("</body>")
    return text + snippet if at < 0 else text[:at] + snippet + text[at:]


# The dot sits in the middle of the screen, where the tablet AOI's centre is meant to be.
TARGET_HTML = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>gazed calibration target</title>
<meta name="viewport" content="width=1280, height=800">
<style>html,body{margin:0;height:100%;overflow:hidden;background:#fff}
#dot{position:absolute;left:50%;top:50%;width:64px;height:64px;margin:-32px 0 0 -32px;
border-radius:50%;background:#d1242f}
#dot div{position:absolute;left:24px;top:24px;width:16px;height:16px;border-radius:50%;
background:#fff}</style></head>
<body><div id="dot"><div></div></div></body></html>
"""

TABLET_HTML = (
    """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>gazed tablet</title>
<meta name="viewport" content="width=1280, height=800">
<style>html,body{margin:0;height:100%;overflow:hidden;background:#fff}
iframe{border:0;width:100%;height:100%;display:block}</style></head>
<body><iframe id="page" src="about:blank"></iframe>
<script>
var key = __KEY__;
var shown = "";
function poll() {
  var r = new XMLHttpRequest();
  r.open("GET", "/" + key + "/state", true);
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

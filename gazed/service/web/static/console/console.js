// The gazed console: draws the pictures the daemon sends over /console/ws and posts the
// experimenter's requests to /console/api. Every picture is whole (the daemon's state as it
// is now), so nothing here keeps state that a missed message could make wrong.
(function () {
  "use strict";

  var COLOURS = { tablet: "#2f6fd0", face: "#e07b1a", elsewhere: "#888", none: "#bbb" };
  var hello = null;
  var previewUrl = null;
  var thumbSource = null;
  // Every element that shows the daemon's live state, with its class when it is unknown:
  // all of them go back to it when the connection drops, so that none shows a stale value.
  var LIVE = {
    session: "", participant: "", condition: "", elapsed: "", page: "", state: "state",
    aoi: "aoi", "watchdog-s": "", fps: "", "frames-lost": "", "inference-ms": "", provider: "",
    robot: "", recording: "", subscribers: "", calibration: "", "why-text": "small"
  };

  function $(id) { return document.getElementById(id); }

  function show(id, value, className) {
    var element = $(id);
    var shown = value === null || value === undefined || value === "" ? "–" : String(value);
    if (element.textContent !== shown) { element.textContent = shown; }
    if (className !== undefined && element.className !== className) { element.className = className; }
  }

  function fixed(value, digits) {
    return typeof value === "number" ? value.toFixed(digits) : null;
  }

  // --- the socket ----------------------------------------------------------------------

  function connect() {
    var scheme = location.protocol === "https:" ? "wss:" : "ws:";
    var socket = new WebSocket(scheme + "//" + location.host + "/console/ws");
    socket.binaryType = "blob";
    socket.onopen = function () {
      show("link", "live", "ok");
      document.body.classList.remove("lost");
      show("preview-none", "no camera frame yet");
    };
    socket.onmessage = function (message) {
      if (typeof message.data !== "string") { onPreview(message.data); return; }
      var data = JSON.parse(message.data);
      if (data.kind === "hello") { onHello(data); } else if (data.kind === "view") { onView(data); }
    };
    socket.onclose = function () {
      show("link", "no connection to gazed: retrying", "bad");
      lost();
      setTimeout(connect, 1000);
    };
  }

  function lost() {
    // What the daemon said last is no longer known to be true.
    document.body.classList.add("lost");
    Object.keys(LIVE).forEach(function (id) { show(id, null, LIVE[id]); });
    show("state-label", "state");
    show("timeline-text", "");
    $("preview").hidden = true;
    $("preview-none").hidden = false;
    show("preview-none", "no connection to gazed");
    showThumb(null);
    var box = $("timeline");
    while (box.lastChild) { box.removeChild(box.lastChild); }
    ["plane", "chart"].forEach(function (id) {
      var canvas = $(id);
      canvas.getContext("2d").clearRect(0, 0, canvas.width, canvas.height);
    });
  }

  function onHello(data) {
    hello = data;
    if (!$("start-participant").value && data.participant) { $("start-participant").value = data.participant; }
    if (data.condition) { $("start-condition").value = data.condition; }
    $("preview-note").textContent = data.preview ? "" : "preview off (console.preview = false)";
  }

  function onPreview(blob) {
    var url = URL.createObjectURL(blob);
    $("preview").src = url;
    $("preview").hidden = false;
    $("preview-none").hidden = true;
    if (previewUrl) { URL.revokeObjectURL(previewUrl); }
    previewUrl = url;
  }

  // --- the picture ---------------------------------------------------------------------

  function onView(view) {
    var session = view.session;
    var running = session && session.running;
    show("session", session ? session.session + (running ? "" : " (ended: " + session.reason + ")") : "no session yet");
    show("participant", session && (session.participant || "(none given)"));
    show("condition", session && session.condition);
    show("elapsed", session && fixed(session.elapsed_s, 1) !== null ? fixed(session.elapsed_s, 1) + " s" : null);
    var page = view.page;
    var words = page ? page.page + " of " + page.of : null;
    var health = view.health;
    if (running && (health.robot_connected === false || health.frames_in === 0)) {
      // The pages and the detector go on when the robot's first frame comes.
      words = (words ? words + ", " : "") + "waiting for the robot";
    }
    show("page", words);
    show("watchdog-s", page && fixed(page.watchdog_s, 1));
    // A button session's detector runs in shadow: it decides nothing (docs/console.md).
    var shadow = session && session.condition === "button";
    show("state-label", shadow ? "shadow detector" : "state");
    var state = running ? view.state : null;
    if (session && !running) {
      show("state", "ended (" + session.reason + ")", "state ended");
    } else {
      show("state", state, "state " + (state || ""));
    }
    show("aoi", view.aoi, "aoi " + (view.aoi || ""));
    showThumb(running && page ? page : null);
    showTimeline(session, view.now);
    showHealth(health, view.calibration);
    drawPlane(view.gaze, view.aoi);
    var idle = !session ? "no session yet" : (running ? null : "no state (the session ended: " + session.reason + ")");
    drawChart(view.evidence, state ? (shadow ? "shadow detector " : "") + state : null, idle);
  }

  function fitThumb() {
    // Pepper's tablet is 1280x800: the page is laid out at that size, then scaled down.
    var box = document.querySelector(".thumb");
    var scale = box.clientWidth / 1280;
    box.style.height = Math.round(800 * scale) + "px";
    $("page-thumb").style.transform = "scale(" + scale + ")";
  }
  window.addEventListener("resize", fitThumb);

  function showThumb(page) {
    var source = page ? page.source : "about:blank";
    if (source !== thumbSource) {
      thumbSource = source;
      var frame = $("page-thumb");
      frame.src = source;
      frame.setAttribute("data-page", page ? String(page.page) : "");
    }
  }

  function showTimeline(session, now) {
    var box = $("timeline");
    var pages = session ? session.timeline : [];
    while (box.children.length > pages.length) { box.removeChild(box.lastChild); }
    var words = [];
    pages.forEach(function (p, index) {
      var seg = box.children[index];
      if (!seg) { seg = document.createElement("div"); box.appendChild(seg); }
      var end = p.advanced !== null ? p.advanced : now;
      var length = p.shown !== null && end !== null ? end - p.shown : null;
      var current = p.advanced === null && session.running;
      seg.className = "seg " + (current ? "current" : (p.reason || ""));
      seg.setAttribute("data-reason", p.reason || "");
      seg.title = "page " + p.page + ": " + (p.reason ? "advanced by " + p.reason : "on screen") +
        (length !== null ? " after " + length.toFixed(1) + " s" : "");
      var html = String(p.page);
      p.states.forEach(function (s) {
        if (length && s[0] !== null) {
          html += '<span class="tick" style="left:' + (100 * (s[0] - p.shown) / length).toFixed(1) + '%" title="' + s[1] + '"></span>';
        }
      });
      p.marks.forEach(function (m) {
        if (length && m !== null) {
          html += '<span class="mark" style="left:' + (100 * (m - p.shown) / length).toFixed(1) + '%" title="marked"></span>';
        }
      });
      if (seg.innerHTML !== html) { seg.innerHTML = html; }
      words.push("p" + p.page + " " + (p.reason || "on screen") + (length !== null ? " " + length.toFixed(1) + " s" : ""));
    });
    show("timeline-text", words.length ? words.join(" · ") + "  (bars: a tick at each state change, ▼ a mark)" : "");
  }

  function showHealth(health, calibration) {
    var fpsIn = fixed(health.fps_in, 1);
    show("fps", (fpsIn === null ? "–" : fpsIn) + " in, " + fixed(health.fps_processed, 1) + " processed");
    show("frames-lost", health.frames_rejected === undefined ? null : health.frames_rejected + " / " + health.frames_skipped);
    show("inference-ms", fixed(health.inference_ms, 1));
    show("provider", health.provider);
    if (health.robot_connected === undefined) { show("robot", null, ""); } else {
      show("robot", health.robot_connected ? "connected" : "away", health.robot_connected ? "ok" : "bad");
    }
    if (health.recording_ok === undefined) { show("recording", null, ""); } else {
      show("recording", health.recording_ok ? "ok" : "failing: " + health.recording_error, health.recording_ok ? "ok" : "bad");
    }
    show("subscribers", health.consoles + " console" + (health.consoles === 1 ? "" : "s") +
      (typeof health.subscribers === "number" ? ", " + health.subscribers + " on the events socket" : ""));
    if (!calibration) { show("calibration", "none yet"); } else {
      var what = (calibration.participant || "anonymous") + ": " + calibration.event;
      if (calibration.event === "failed") { what += " (" + calibration.error + ")"; }
      if (calibration.event === "finished") {
        what += calibration.improves ? ", its correction raises the hit rates" : ", no correction needed";
      }
      show("calibration", what);
    }
  }

  // --- the robot plane -----------------------------------------------------------------

  function drawPlane(gaze, aoi) {
    var canvas = $("plane");
    var context = canvas.getContext("2d");
    context.clearRect(0, 0, canvas.width, canvas.height);
    if (!hello) { return; }
    var tablet = hello.geometry.tablet, face = hello.geometry.face;
    var margin = 0.12;
    var x0 = Math.min(tablet[0], face[0]) - margin, x1 = Math.max(tablet[2], face[2]) + margin;
    var y0 = Math.min(tablet[1], face[1]) - margin, y1 = Math.max(tablet[3], face[3]) + margin;
    // One scale for both axes: the areas are drawn to scale.
    var scale = Math.min(canvas.width / (x1 - x0), canvas.height / (y1 - y0));
    var dx = (canvas.width - (x1 - x0) * scale) / 2, dy = (canvas.height - (y1 - y0) * scale) / 2;
    function px(x) { return dx + (x - x0) * scale; }
    function py(y) { return dy + (y - y0) * scale; }
    [["tablet", tablet], ["face", face]].forEach(function (area) {
      var r = area[1];
      context.fillStyle = COLOURS[area[0]] + (aoi === area[0] ? "55" : "18");
      context.strokeStyle = COLOURS[area[0]];
      context.lineWidth = aoi === area[0] ? 3 : 1;
      context.fillRect(px(r[0]), py(r[1]), (r[2] - r[0]) * scale, (r[3] - r[1]) * scale);
      context.strokeRect(px(r[0]), py(r[1]), (r[2] - r[0]) * scale, (r[3] - r[1]) * scale);
      context.fillStyle = COLOURS[area[0]];
      context.font = "12px sans-serif";
      // Beside the area, where the gaze points do not cover it.
      context.fillText(area[0], px(r[2]) + 6, py(r[1]) + 12);
    });
    context.fillStyle = "#999";
    context.fillText("0.1 m", 8, canvas.height - 8);
    context.fillRect(8, canvas.height - 24, 0.1 * scale, 3);
    var points = gaze.filter(function (g) { return g[1] !== null && g[2] !== null; });
    points.forEach(function (g, index) {
      var x = Math.max(0, Math.min(canvas.width, px(g[1])));
      var y = Math.max(0, Math.min(canvas.height, py(g[2])));
      var newest = index === points.length - 1;
      context.globalAlpha = newest ? 1 : 0.15 + 0.6 * index / points.length;
      context.fillStyle = COLOURS[g[3]] || "#000";
      context.beginPath();
      context.arc(x, y, newest ? 7 : 3.5, 0, 2 * Math.PI);
      context.fill();
    });
    context.globalAlpha = 1;
  }

  // --- why the detector decides --------------------------------------------------------

  // ``state`` is the words for the detector's state, ``idle`` what to say instead of the
  // evidence when no session runs.
  function drawChart(evidence, state, idle) {
    var canvas = $("chart");
    var context = canvas.getContext("2d");
    var w = canvas.width, h = canvas.height, left = 30, bottom = 18, top = 8;
    context.clearRect(0, 0, w, h);
    function py(v) { return top + (h - bottom - top) * (1 - v); }
    context.strokeStyle = "#ccc";
    context.fillStyle = "#777";
    context.font = "11px sans-serif";
    [0, 0.5, 1].forEach(function (v) {
      var y = py(v);
      context.beginPath(); context.moveTo(left, y + 0.5); context.lineTo(w, y + 0.5); context.stroke();
      context.fillText(v.toFixed(1), 2, y + 4);
    });
    var newest = evidence.length ? evidence[evidence.length - 1] : null;
    if (idle) {
      show("why-text", idle);
      return;
    }
    if (!newest) {
      show("why-text", /disengaged$/.test(state || "") ? state + ": the page is done" : "no page is waiting for a decision");
      return;
    }
    // The page's samples so far, up to the last 20 s (the daemon keeps no more).
    var span = Math.max(5, Math.min(20, Math.ceil(newest[0] - evidence[0][0])));
    function px(t) { return left + (w - left) * (1 - (newest[0] - t) / span); }
    context.fillText("−" + span + " s", left, h - 4);
    context.fillText("now", w - 24, h - 4);
    context.setLineDash([5, 4]);
    context.strokeStyle = "#333";
    context.beginPath();
    evidence.forEach(function (e, i) { if (i === 0) { context.moveTo(px(e[0]), py(e[2])); } else { context.lineTo(px(e[0]), py(e[2])); } });
    context.stroke();
    context.setLineDash([]);
    context.lineWidth = 2;
    for (var i = 1; i < evidence.length; i += 1) {
      var a = evidence[i - 1], b = evidence[i];
      if (a[1] === null || b[1] === null) { continue; }
      context.strokeStyle = COLOURS[b[3]] || "#000";
      context.beginPath(); context.moveTo(px(a[0]), py(a[1])); context.lineTo(px(b[0]), py(b[1])); context.stroke();
    }
    context.lineWidth = 1;
    var tau = newest[3] === "tablet" ? "τe" : "τd";
    var share = newest[1] === null ? "no samples yet" : (100 * newest[1]).toFixed(0) + " %";
    show("why-text", (state ? state + ": " : "") + newest[3] + " share " + share + " against " + tau + " = " +
      (100 * newest[2]).toFixed(0) + " % (it must exceed it, over a full window)");
  }

  // --- the controls --------------------------------------------------------------------

  function send(request) {
    show("reply", request.cmd + ": …", "");
    fetch("/console/api", {
      method: "POST",
      headers: { "Content-Type": "application/json" },
      credentials: "same-origin",
      body: JSON.stringify(request)
    }).then(function (response) {
      return response.json().catch(function () { return { ok: false, error: "HTTP " + response.status }; });
    }).then(function (reply) {
      var fields = Object.keys(reply).filter(function (k) { return k !== "ok" && k !== "error"; });
      var words = fields.map(function (k) { return k + " " + JSON.stringify(reply[k]); }).join(", ");
      show("reply", request.cmd + ": " + (reply.ok ? "ok" + (words ? ", " + words : "") : "refused: " + reply.error), reply.ok ? "" : "bad");
    }).catch(function (why) {
      show("reply", request.cmd + ": no answer from gazed (" + why + ")", "bad");
    });
  }

  $("start-form").addEventListener("submit", function (event) {
    event.preventDefault();
    send({ cmd: "start", participant: $("start-participant").value, condition: $("start-condition").value });
  });
  $("stop-button").addEventListener("click", function () { send({ cmd: "stop" }); });
  $("mark-button").addEventListener("click", function () { send({ cmd: "mark" }); });
  $("calibrate-button").addEventListener("click", function () {
    send({ cmd: "calibrate", participant: $("start-participant").value });
  });
  document.addEventListener("keydown", function (event) {
    var typing = event.target && (event.target.tagName === "INPUT" || event.target.tagName === "SELECT");
    if (event.key === "m" && !typing && !event.ctrlKey && !event.metaKey && !event.altKey) {
      event.preventDefault();
      send({ cmd: "mark" });
    }
  });

  fitThumb();
  connect();
}());

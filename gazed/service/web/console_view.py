"""What the experimenter's console shows, kept up to date from the daemon's events.

:class:`ConsoleView` listens to every event as it is published (in process), from the daemon's
start, whether a console is open or not; :meth:`ConsoleView.view` is the whole picture as one
JSON-ready map, sent whole a few times a second, so that a browser never rebuilds state from
a stream it may have missed part of (docs/console.md, "How it stays right").
"""

from __future__ import annotations

import math
import secrets
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import quote

from gazed.config import Config
from gazed.service.bus import payloads
from gazed.service.bus.events import Event, Payload, Topic
from gazed.service.scenario_folder import ScenarioFolder

TRAIL_S = 3.0
"""How much of the smoothed gaze the plane shows."""
EVIDENCE_S = 20.0
"""How much of the detector's window share the strip chart shows (the current page's)."""
RATE_S = 2.0
"""The span the frame rates are measured over (host seconds)."""
TRAIL_MAX = 600
"""The most gaze points or shares kept: a minute at 10 Hz; a faster camera keeps less time."""


@dataclass(slots=True)
class _Page:
    """One page of the session as the timeline shows it."""

    page: int
    shown: float | None
    deadline: float | None
    advanced: float | None = None
    reason: str | None = None
    states: list[tuple[float | None, str]] = field(default_factory=list)
    marks: list[float | None] = field(default_factory=list)

    def fields(self) -> dict[str, Any]:
        return {
            "page": self.page,
            "shown": self.shown,
            "deadline": self.deadline,
            "advanced": self.advanced,
            "reason": self.reason,
            "states": [list(s) for s in self.states],
            "marks": list(self.marks),
        }


@dataclass(slots=True)
class _Session:
    """The session running, or the one that ended last."""

    session: str
    participant: str
    condition: str
    pages: int
    started: float | None
    started_host: float
    """When it started on the host clock: its elapsed time before the robot's first frame
    (the frame clock has no now until then)."""
    ended: float | None = None
    ended_host: float | None = None
    reason: str | None = None
    timeline: list[_Page] = field(default_factory=list)


class ConsoleView:
    """The console's picture of the daemon. ``now_s`` is the frame clock's now (None before
    the first frame), ``host_s`` a monotonic host clock for the frame rates."""

    def __init__(
        self,
        config: Config,
        scenario: ScenarioFolder,
        *,
        now_s: Callable[[], float | None],
        host_s: Callable[[], float],
    ) -> None:
        self._scenario = scenario
        self.scenario_key = secrets.token_urlsafe(18)
        """The key of the scenario's files for the thumbnail (``/console/scenario/<key>/``):
        its frame is sandboxed, so it sends no cookie, and in token mode its page's images
        would be refused. The key reads the scenario's files only, and only the picture,
        which needs the console's own access, gives it."""
        # Health comes every events.health_s: only a longer silence makes fps in unknown.
        self._health_silence_s = 2 * max(RATE_S, config.events.health_s)
        self._now_s = now_s
        self._host_s = host_s
        aoi = config.aoi
        self.geometry = {
            "tablet": [aoi.tablet.x_min, aoi.tablet.y_min, aoi.tablet.x_max, aoi.tablet.y_max],
            "face": [aoi.face.x_min, aoi.face.y_min, aoi.face.x_max, aoi.face.y_max],
        }
        """The AOIs on the robot plane, metres (x right, y down), as the plane draws them."""
        self._session: _Session | None = None
        self._state: str | None = None
        self._gaze: deque[tuple[float, float | None, float | None, str]] = deque(maxlen=TRAIL_MAX)
        self._aoi: str | None = None
        """The newest gaze sample's AOI."""
        self._evidence: deque[tuple[float, float | None, float, str]] = deque(maxlen=TRAIL_MAX)
        self._health: dict[str, Any] = {}
        self._calibration: dict[str, Any] | None = None
        self._frames_in: deque[tuple[float, int]] = deque()
        self._processed: deque[float] = deque()

    # --- the events -----------------------------------------------------------------

    def on_event(self, event: Event[Any]) -> None:
        """Take one event in (a listener of the event publisher)."""
        t = _number(event.t)
        payload = event.payload
        if isinstance(payload, payloads.Gaze):
            self._on_gaze(t, payload)
        elif isinstance(payload, payloads.Health):
            self._health = event.fields()
            now = self._host_s()
            self._frames_in.append((now, payload.frames_in))
            self._trim(now)
        elif isinstance(payload, payloads.SessionStarted):
            self._session = _Session(
                session=event.session,
                participant=payload.participant,
                condition=payload.condition,
                pages=payload.pages,
                started=t,
                started_host=self._host_s(),
            )
            self._state = None
            self._evidence.clear()
        elif isinstance(payload, payloads.SessionEnded):
            if self._session is not None:
                self._session.ended = t
                self._session.ended_host = self._host_s()
                self._session.reason = payload.reason
                self._state = None
        elif event.topic == Topic.CALIBRATION:
            self._calibration = {k: v for k, v in event.fields().items() if k not in {"v", "seq"}}
        else:
            self._on_page_event(t, payload)

    def _on_gaze(self, t: float | None, gaze: payloads.Gaze) -> None:
        now = self._host_s()
        self._processed.append(now)
        self._trim(now)
        self._aoi = aoi = gaze.aoi
        if t is None:
            return
        x, y = _number(gaze.x, 4), _number(gaze.y, 4)
        self._gaze.append((round(t, 3), x, y, aoi))
        window = gaze.window
        if window is not None and self._session is not None:
            threshold = _number(window.threshold)
            if threshold is not None:
                share = _number(window.share, 3)
                self._evidence.append((round(t, 3), share, threshold, window.aoi))

    def _on_page_event(self, t: float | None, payload: Payload) -> None:
        """A page shown or advanced, a state change, a mark: on the running session's
        timeline."""
        session = self._session
        if session is None or session.ended is not None:
            return
        if isinstance(payload, payloads.PageShown):
            session.timeline.append(_Page(payload.page, t, _number(payload.deadline)))
            self._state = "idle"
            self._evidence.clear()
            return
        current = session.timeline[-1] if session.timeline else None
        on_a_page = payloads.PageAdvanced | payloads.StateChanged | payloads.Mark
        if current is None or not isinstance(payload, on_a_page) or current.page != payload.page:
            return
        if isinstance(payload, payloads.PageAdvanced):
            current.advanced, current.reason = t, payload.reason
        elif isinstance(payload, payloads.StateChanged):
            self._state = payload.to_state
            current.states.append((t, self._state))
        elif isinstance(payload, payloads.Mark):
            current.marks.append(t)

    # --- the picture ----------------------------------------------------------------

    def view(self, consoles: int) -> dict[str, Any]:
        """Everything the console shows now, as plain JSON values; ``consoles`` is how
        many are open."""
        now = self._now_s()
        return {
            "now": now,
            "session": self._session_fields(now),
            "page": self._page_fields(now),
            "state": self._state,
            "aoi": self._aoi,
            "gaze": [list(g) for g in self._gaze if now is None or g[0] > now - TRAIL_S],
            "evidence": self._evidence_fields(),
            "health": {**self._health, **self._rates(), "consoles": consoles},
            "calibration": self._calibration,
        }

    def _session_fields(self, now: float | None) -> dict[str, Any] | None:
        session = self._session
        if session is None:
            return None
        end = session.ended if session.ended is not None else now
        if end is not None and session.started is not None:
            elapsed = end - session.started
        else:  # no frame from the robot yet (or none while it ran): the host's time
            host_end = session.ended_host if session.ended_host is not None else self._host_s()
            elapsed = host_end - session.started_host
        return {
            "session": session.session,
            "participant": session.participant,
            "condition": session.condition,
            "pages": session.pages,
            "elapsed_s": elapsed,
            "running": session.ended is None,
            "reason": session.reason,
            "timeline": [p.fields() for p in session.timeline],
        }

    def _page_fields(self, now: float | None) -> dict[str, Any] | None:
        """The page on the tablet: its number, the thumbnail's source, the watchdog."""
        session = self._session
        if session is None or not session.timeline:
            return None
        current = session.timeline[-1]
        pages = self._scenario.pages
        source = ""
        if 1 <= current.page <= len(pages):
            shown = pages[current.page - 1]
            keyed = f"/console/scenario/{self.scenario_key}/"
            source = shown.url or keyed + quote(shown.file or "")
        waiting = session.ended is None and current.advanced is None
        watchdog = None
        if waiting and current.deadline is not None and now is not None:
            watchdog = max(0.0, current.deadline - now)
        return {
            "page": current.page,
            "of": session.pages,
            "source": source,
            "watchdog_s": watchdog,
        }

    def _evidence_fields(self) -> list[list[Any]]:
        newest = self._evidence[-1][0] if self._evidence else 0.0
        return [list(e) for e in self._evidence if e[0] > newest - EVIDENCE_S]

    def _rates(self) -> dict[str, float | None]:
        """Frames per second in (from the robot) and processed (through the core), over
        the last :data:`RATE_S` host seconds."""
        now = self._host_s()
        self._trim(now)
        processed, frames_in = self._processed, self._frames_in
        fps_in = None
        if len(frames_in) >= 2 and frames_in[-1][0] > frames_in[0][0]:
            (t0, n0), (t1, n1) = frames_in[0], frames_in[-1]
            fps_in = max(0.0, (n1 - n0) / (t1 - t0))
        if frames_in and frames_in[-1][0] < now - self._health_silence_s:
            fps_in = None
        return {"fps_in": fps_in, "fps_processed": len(processed) / RATE_S}

    def _trim(self, now: float) -> None:
        """Forget the arrivals older than the rates' span (one health event before it is
        kept, the start of the count)."""
        processed, frames_in = self._processed, self._frames_in
        while processed and processed[0] < now - RATE_S:
            processed.popleft()
        while len(frames_in) > 2 and frames_in[1][0] < now - RATE_S:
            frames_in.popleft()


def _number(value: Any, digits: int | None = None) -> float | None:
    """A finite number from the events (a bool is not one), else None; rounded to
    ``digits`` (the console draws millimetres and milliseconds, no finer)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value) if digits is None else round(float(value), digits)

"""Independent reference implementation of the replay computation, for differential tests.

Written from ``/work/shared/docs/algorithm.md`` (sections 1 and 3-10) alone, without
reading or importing the production code in ``gazed/``. It favours clarity over speed:
windows are recomputed by scanning every sample of the page, state lives in plain
variables and lists. :func:`reference_replay` returns the events that
``gazed replay --json`` (plus ``--samples`` when ``samples`` is true) prints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

Vec3 = tuple[float, float, float]
Rect = tuple[float, float, float, float]

GAZE_LABELS = ("tablet", "face", "elsewhere")

# Sort rank of each event kind at equal time (section 10).
RANK = {"sample": 0, "state": 1, "advance": 2, "page": 3}


def to_us(seconds: float) -> int:
    """Seconds to integer microseconds, the unit of every time comparison (section 1)."""
    return round(seconds * 1e6)


def from_us(us: int) -> float:
    """Integer microseconds back to output seconds."""
    return us / 1e6


@dataclass
class Frame:
    """One input row after smoothing, projection and AOI mapping."""

    t_us: int
    label: str
    x: float | None
    y: float | None


@dataclass
class Event:
    """One output event with what is needed to sort it."""

    t_us: int
    kind: str
    seq: int
    payload: dict[str, object]


@dataclass
class Emitter:
    """Collects events in generation order."""

    events: list[Event] = field(default_factory=list)

    def emit(self, t_us: int, kind: str, **fields: object) -> None:
        payload: dict[str, object] = {"event": kind, "t": from_us(t_us)}
        payload.update(fields)
        self.events.append(Event(t_us, kind, len(self.events), payload))

    def sorted_payloads(self) -> list[dict[str, object]]:
        # Stable sort on (t_us, rank); generation order breaks the remaining ties.
        ordered = sorted(self.events, key=lambda e: (e.t_us, RANK[e.kind], e.seq))
        return [e.payload for e in ordered]


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def gaze_direction(yaw_rad: float, pitch_rad: float) -> Vec3:
    """Gaze direction in camera frame C (section 1)."""
    return (
        -math.cos(pitch_rad) * math.sin(yaw_rad),
        -math.sin(pitch_rad),
        -math.cos(pitch_rad) * math.cos(yaw_rad),
    )


def project(
    d: Vec3, eye: Vec3, rotation: tuple[tuple[float, float, float], ...], origin: Vec3
) -> tuple[float, float] | None:
    """Ray-plane intersection of section 4; None when there is no intersection."""
    n: Vec3 = (rotation[0][2], rotation[1][2], rotation[2][2])
    denom = dot(n, d)
    if abs(denom) < 1e-9:
        return None
    t_minus_o: Vec3 = (origin[0] - eye[0], origin[1] - eye[1], origin[2] - eye[2])
    s = dot(n, t_minus_o) / denom
    if s <= 0:
        return None
    p3: Vec3 = (eye[0] + s * d[0], eye[1] + s * d[1], eye[2] + s * d[2])
    rel: Vec3 = (p3[0] - origin[0], p3[1] - origin[1], p3[2] - origin[2])
    # (x, y, _) = R_s^T . rel, i.e. x and y are rel projected on R_s's first two columns.
    x = rotation[0][0] * rel[0] + rotation[1][0] * rel[1] + rotation[2][0] * rel[2]
    y = rotation[0][1] * rel[0] + rotation[1][1] * rel[1] + rotation[2][1] * rel[2]
    return (x, y)


def inside(x: float, y: float, rect: Rect) -> bool:
    """Inclusive rectangle test (section 5)."""
    x_min, y_min, x_max, y_max = rect
    return x_min <= x <= x_max and y_min <= y <= y_max


def aoi_label(point: tuple[float, float] | None, tablet: Rect, face: Rect) -> str:
    """The paper's M(p): tablet, then face, then elsewhere (section 5)."""
    if point is None:
        return "elsewhere"
    # AMBIGUOUS: the AOI test uses the unrounded plane point; round(v, 6) is only for output.
    if inside(point[0], point[1], tablet):
        return "tablet"
    if inside(point[0], point[1], face):
        return "face"
    return "elsewhere"


def label_angle_rows(
    rows: list[tuple[float, float | None, float | None]],
    *,
    window: int,
    max_gap_s: float,
    yaw_sign: int,
    pitch_sign: int,
    eye_position_m: Vec3,
    plane_rotation: tuple[tuple[float, float, float], ...],
    plane_origin_m: Vec3,
    tablet: Rect,
    face: Rect,
) -> list[Frame]:
    """Smoothing (section 3), projection (section 4) and AOI mapping (section 5) per frame."""
    max_gap_us = to_us(max_gap_s)
    buffer: list[tuple[float, float]] = []  # (yaw_rad, pitch_rad) of recent gaze samples
    previous_gaze_us: int | None = None
    frames: list[Frame] = []
    for t, yaw_raw, pitch_raw in rows:
        t_us = to_us(t)
        if yaw_raw is None or pitch_raw is None:
            # No face: no gaze; the smoothing buffer is left untouched.
            frames.append(Frame(t_us, "none", None, None))
            continue
        yaw_rad = math.radians(yaw_sign * yaw_raw)
        pitch_rad = math.radians(pitch_sign * pitch_raw)
        if previous_gaze_us is not None and t_us - previous_gaze_us > max_gap_us:
            buffer = []
        buffer.append((yaw_rad, pitch_rad))
        buffer = buffer[-window:]
        previous_gaze_us = t_us
        # AMBIGUOUS: "moving average of yaw and pitch" read as the plain arithmetic mean of
        # each angle (in radians, after signs), not an average of direction vectors.
        mean_yaw = sum(b[0] for b in buffer) / len(buffer)
        mean_pitch = sum(b[1] for b in buffer) / len(buffer)
        d = gaze_direction(mean_yaw, mean_pitch)
        point = project(d, eye_position_m, plane_rotation, plane_origin_m)
        label = aoi_label(point, tablet, face)
        if point is None:
            frames.append(Frame(t_us, label, None, None))
        else:
            frames.append(Frame(t_us, label, round(point[0], 6), round(point[1], 6)))
    return frames


def share(window_labels: list[str], aoi: str) -> float:
    """Share of an AOI among the window's samples (section 6)."""
    return sum(1 for label in window_labels if label == aoi) / len(window_labels)


def window_labels(page_samples: list[tuple[int, str]], t_us: int, w_us: int) -> list[str]:
    """Labels of the page's samples appended so far with t - W < t_j <= t."""
    return [label for t_j, label in page_samples if t_us - w_us < t_j <= t_us]


def decided(
    page_samples: list[tuple[int, str]],
    t_us: int,
    t0_us: int,
    *,
    w_us: int,
    aoi: str,
    tau: float,
    min_samples: int,
) -> bool:
    """Whether the share of ``aoi`` over the last ``w_us`` exceeds ``tau`` (section 6)."""
    if t_us - t0_us < w_us:
        return False  # the page has not been shown for a full window yet
    labels = window_labels(page_samples, t_us, w_us)
    # AMBIGUOUS: with min_samples <= 0 an empty window still takes no decision (its share
    # is undefined).
    if not labels or len(labels) < min_samples:
        return False
    return share(labels, aoi) > tau


def detector_step(
    state: str,
    page_samples: list[tuple[int, str]],
    t_us: int,
    t0_us: int,
    *,
    w_e_us: int,
    w_d_us: int,
    tau_e: float,
    tau_d: float,
    min_samples: int,
) -> str | None:
    """The state entered after appending the sample at ``t_us``, or None; one step at most."""
    if state == "idle" and decided(
        page_samples, t_us, t0_us, w_us=w_e_us, aoi="tablet", tau=tau_e, min_samples=min_samples
    ):
        return "engaged"
    if state == "engaged" and decided(
        page_samples, t_us, t0_us, w_us=w_d_us, aoi="face", tau=tau_d, min_samples=min_samples
    ):
        return "disengaged"
    return None


def reference_replay(
    rows: list[tuple[float, float | None, float | None]] | list[tuple[float, str]],
    *,
    pages: int = 7,
    transition_s: float = 0.0,
    timeout_s: float = 10.0,
    window: int = 3,
    max_gap_s: float = 0.5,
    yaw_sign: int = 1,
    pitch_sign: int = 1,
    eye_position_m: Vec3 = (0.0, -0.15, 1.0),
    plane_rotation: tuple[tuple[float, float, float], ...] = (
        (1.0, 0.0, 0.0),
        (0.0, 1.0, 0.0),
        (0.0, 0.0, 1.0),
    ),
    plane_origin_m: Vec3 = (0.0, 0.0, 0.0),
    tablet: Rect = (-0.15, 0.15, 0.15, 0.40),
    face: Rect = (-0.15, -0.15, 0.15, 0.12),
    w_e: float = 1.0,
    w_d: float = 1.0,
    tau_e: float = 0.40,
    tau_d: float = 0.50,
    min_samples: int = 2,
    count_missing: bool = False,
    samples: bool = True,
) -> list[dict[str, object]]:
    """Events of ``gazed replay --json`` for already parsed, valid rows, in output order."""
    # AMBIGUOUS: an empty trace shows no page at all (there is no first row's t).
    if not rows:
        return []

    # --- per-frame stage: labels and plane points -------------------------------------
    frames: list[Frame]
    if len(rows[0]) == 2:
        frames = []
        for aoi_row in rows:
            assert len(aoi_row) == 2
            frames.append(Frame(to_us(aoi_row[0]), str(aoi_row[1]), None, None))
    else:
        angle_rows: list[tuple[float, float | None, float | None]] = []
        for angle_row in rows:
            assert len(angle_row) == 3
            angle_rows.append((angle_row[0], angle_row[1], angle_row[2]))
        frames = label_angle_rows(
            angle_rows,
            window=window,
            max_gap_s=max_gap_s,
            yaw_sign=yaw_sign,
            pitch_sign=pitch_sign,
            eye_position_m=eye_position_m,
            plane_rotation=plane_rotation,
            plane_origin_m=plane_origin_m,
            tablet=tablet,
            face=face,
        )

    transition_us = to_us(transition_s)
    timeout_us = to_us(timeout_s)
    w_e_us = to_us(w_e)
    w_d_us = to_us(w_d)
    last_us = frames[-1].t_us

    out = Emitter()

    # --- scenario state ---------------------------------------------------------------
    # mode is "shown" (page `page` is on screen since t0_us), "transition" (page `page`
    # has advanced, page + 1 is due at next_show_us) or "ended".
    page = 1
    mode = "shown"
    t0_us = frames[0].t_us
    next_show_us = 0
    detector_state = "idle"
    page_samples: list[tuple[int, str]] = []
    out.emit(t0_us, "page", page=page)

    def page_advanced(at_us: int) -> None:
        nonlocal mode, next_show_us
        if page >= pages:
            mode = "ended"
        else:
            mode = "transition"
            next_show_us = at_us + transition_us

    def catch_up(now_us: int) -> None:
        """Fire every watchdog advance and page show due at or before now_us."""
        nonlocal mode, page, t0_us, detector_state, page_samples
        while True:
            if mode == "shown" and now_us >= t0_us + timeout_us:
                # Ties go to the watchdog: a row at the deadline does not count for the page.
                deadline_us = t0_us + timeout_us
                out.emit(deadline_us, "advance", page=page, reason="timeout")
                page_advanced(deadline_us)
            elif mode == "transition" and now_us >= next_show_us:
                page += 1
                mode = "shown"
                t0_us = next_show_us
                detector_state = "idle"
                page_samples = []
                out.emit(t0_us, "page", page=page)
            else:
                return

    for frame in frames:
        t_us = frame.t_us
        catch_up(t_us)

        is_sample = frame.label in GAZE_LABELS or (frame.label == "none" and count_missing)
        counted_page: int | None = None
        if mode == "shown" and is_sample:
            # Here t0_us <= t_us < t0_us + timeout_us holds, thanks to catch_up.
            counted_page = page
            page_samples.append((t_us, frame.label))
            new_state = detector_step(
                detector_state,
                page_samples,
                t_us,
                t0_us,
                w_e_us=w_e_us,
                w_d_us=w_d_us,
                tau_e=tau_e,
                tau_d=tau_d,
                min_samples=min_samples,
            )
            if new_state is not None:
                out.emit(t_us, "state", page=page, **{"from": detector_state, "to": new_state})
                detector_state = new_state
                if new_state == "disengaged":
                    # Gaze completion: the deciding sample belongs to this page.
                    out.emit(t_us, "advance", page=page, reason="gaze")
                    page_advanced(t_us)

        if samples:
            out.emit(
                t_us,
                "sample",
                page=counted_page,
                aoi=frame.label,
                x=frame.x,
                y=frame.y,
            )

    # Watchdog advances and page shows are emitted up to the last row's t, inclusive.
    catch_up(last_us)

    return out.sorted_payloads()

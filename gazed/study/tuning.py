"""Parameter search over recordings (``gazed tune``): a fast evaluator equal to the core.

Each point is scored by timing-aware accuracy (algorithm.md section 9) with
:func:`score_outcomes`: a paper session by :func:`evaluate`, labelled once per N, an
adaptive one by a replay (:func:`replay_outcomes`), its keys (:data:`ADAPTIVE`) joining the
point. docs/tuning-adaptive.md, "Why it is slower", says why.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gazed.config import Config
from gazed.config.builders import gaze_mapper
from gazed.core.aoi import Aoi
from gazed.core.metrics import PageOutcome
from gazed.core.pages import Mode, Reason
from gazed.core.timebase import to_us
from gazed.errors import RecordingError, UsageError
from gazed.record.reader import NEVER_US, Recording
from gazed.study.replay import replay_recording

PAPER_N = (1, 3, 5, 10, 15)
PAPER_W_S = (0.5, 1.0, 1.5, 2.0, 3.0)
_CODES = {Aoi.NONE: 0, Aoi.TABLET: 1, Aoi.FACE: 2, Aoi.ELSEWHERE: 3}

Ints = npt.NDArray[np.int64]
Bools = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class Knob:
    """One of the adaptive detector's parameters the search varies: its ``[adaptive]`` key
    (as in :attr:`Params.adaptive`) and the Bayesian search's range."""

    key: str
    low: float
    high: float
    step: float


ADAPTIVE = (
    Knob("sigma_deg", 2.0, 20.0, 0.1),
    Knob("bias_sd_deg", 1.0, 20.0, 0.1),
    Knob("tablet_span_s", 0.5, 15.0, 0.05),
    Knob("face_lag_s", 0.0, 1.5, 0.05),
    Knob("tablet_from_s", 0.0, 2.0, 0.05),
    Knob("min_offset_deg", 0.0, 6.0, 0.1),
)
"""The adaptive parameters in the search: the mixture's spread and its prior on the offset,
and the anchor windows. ``pool`` and ``max_offset_deg`` are safety bounds, and ``look_s``
is set from the simulated population: none is tuned."""


@dataclass(frozen=True, slots=True)
class Params:
    """One point of the search."""

    n: int
    w_e_s: float
    w_d_s: float
    tau_e: float
    tau_d: float
    adaptive: tuple[tuple[str, float], ...] = ()
    """The adaptive parameters this point sets, ``([adaptive] key, value)`` in
    :data:`ADAPTIVE` order; a key left out keeps the session's own value. Empty on a paper
    point, which is then what it always was."""

    def __post_init__(self) -> None:
        order = [k.key for k in ADAPTIVE]
        keys = [key for key, _ in self.adaptive]
        if any(key not in order for key in keys) or keys != sorted(keys, key=order.index):
            raise ValueError(f"Params.adaptive: keys of {', '.join(order)}, in that order")

    def overrides(self) -> list[str]:
        """The point as ``--set`` overrides."""
        return [
            f"smoothing.window={self.n}",
            f"detector.w_e={self.w_e_s!r}",
            f"detector.w_d={self.w_d_s!r}",
            f"detector.tau_e={self.tau_e!r}",
            f"detector.tau_d={self.tau_d!r}",
            *(f"adaptive.{key}={value!r}" for key, value in self.adaptive),
        ]


@dataclass(frozen=True, slots=True)
class Session:
    """What the evaluator needs of one recording, labels aside."""

    participant: str
    condition: Mode
    config: Config
    t_us: Ints
    """Frame capture times, in processing order (non-decreasing)."""
    counts: Bools
    """Frames that may count for a page (not ``late``)."""
    raw: list[tuple[float | None, float | None, tuple[float, float, float] | None, float | None]]
    """Per frame: raw yaw, raw pitch, eye, spread."""
    first_show_us: int
    gaps_us: list[int]
    timeouts_us: list[int]
    presses_us: list[int]
    """``button`` sessions: the press of each page, in order."""
    end_us: int
    truth_us: dict[int, int]
    """Page -> ground-truth completion time."""
    recording: Recording
    overrides: tuple[str, ...]
    """The ``--set`` overrides that made :attr:`config` of the recorded configuration."""

    @property
    def pages(self) -> int:
        """How many pages the scenario has."""
        return len(self.timeouts_us)

    @property
    def exact(self) -> bool:
        """Whether each point needs a replay (``detector.kind = "adaptive"``)."""
        return self.config.detector.kind == "adaptive"

    @property
    def name(self) -> str:
        """The recording's session name."""
        return self.recording.session


def session_of(
    recording: Recording, truth_us: dict[int, int] | None = None, overrides: Sequence[str] = ()
) -> Session:
    """A recording prepared for the search, its configuration with ``--set`` ``overrides``;
    ground truth ``truth_us``, else the recording's own (:meth:`Recording.ground_truth`)."""
    config = recording.config(overrides)
    timeouts_us = recording.timeouts_us
    if config.scenario.timeout_s != recording.run_config.scenario.timeout_s:
        # As a replay does: a new timeout applies to every page.
        timeouts_us = [to_us(config.scenario.timeout_s)] * recording.pages
    frames = recording.frames()
    for previous, frame in itertools.pairwise(frames):
        if frame.t_us < previous.t_us:
            raise RecordingError(
                f"{recording.folder}: capture times go backwards at {frame.t_us} us (the "
                "robot's clock stepped); gazed tune needs them in order"
            )
    first_shown_us = recording.first_shown_us
    if truth_us is None:
        truth_us = recording.ground_truth()
    t = np.array([f.t_us for f in frames], dtype=np.int64)
    return Session(
        participant=recording.participant,
        condition=Mode(recording.condition),
        config=config,
        t_us=t,
        counts=np.array([not f.late for f in frames], dtype=np.bool_),
        raw=[(f.yaw_raw, f.pitch_raw, f.eye_m, f.spread_deg) for f in frames],
        first_show_us=NEVER_US if first_shown_us is None else first_shown_us,
        gaps_us=recording.gaps_us(),
        timeouts_us=timeouts_us,
        presses_us=recording.presses_us(),
        end_us=recording.end_us,
        truth_us=truth_us,
        recording=recording,
        overrides=tuple(overrides),
    )


def detector_kind(sessions: Sequence[Session]) -> str:
    """The one detector kind of ``sessions`` (their configurations with the overrides);
    a mix cannot be searched together, the points of the two have different parameters."""
    kinds: dict[str, list[str]] = {}
    for session in sessions:
        kinds.setdefault(session.config.detector.kind, []).append(session.name)
    if len(kinds) > 1:
        mix = "; ".join(f"{kind}: {_some(names)}" for kind, names in sorted(kinds.items()))
        raise UsageError(
            f"the recordings mix detector kinds ({mix}): tune one kind at a time, or give "
            "them all one with --set detector.kind=paper or --set detector.kind=adaptive"
        )
    return next(iter(kinds), "paper")


def _some(names: Sequence[str], shown: int = 3) -> str:
    more = f" and {len(names) - shown} more" if len(names) > shown else ""
    return ", ".join(names[:shown]) + more


def labels(session: Session, n: int) -> npt.NDArray[np.int8]:
    """Each frame's AOI code with smoothing window ``n`` (0 none, 1 tablet, 2 face,
    3 elsewhere). Paper sessions only: an adaptive session's labels depend on its decisions."""
    if session.exact:
        raise ValueError("labels: an adaptive session has no labels ahead of its decisions")
    base = session.config
    config = dataclasses.replace(base, smoothing=dataclasses.replace(base.smoothing, window=n))
    mapper = gaze_mapper(config)
    codes = np.empty(len(session.raw), dtype=np.int8)
    times = session.t_us.tolist()
    for i, (t, (yaw, pitch, eye, spread)) in enumerate(zip(times, session.raw, strict=True)):
        codes[i] = _CODES[mapper(t, yaw, pitch, eye, spread).aoi]
    return codes


def evaluate(session: Session, codes: npt.NDArray[np.int8], params: Params) -> list[PageOutcome]:
    """The page outcomes the core would produce on this session with ``params`` (labels
    made with ``params.n``): the fast path, paper sessions only.

    It walks the pages as the core does (page k+1 shown its recorded transition after the
    advance of page k), but computes each page's window shares for all its samples at once
    with prefix sums. It decides exactly what :func:`replay_recording` decides: the tests
    check every grid point of a test set."""
    detector = session.config.detector
    w_e, w_d = to_us(params.w_e_s), to_us(params.w_d_s)
    min_samples = detector.min_samples
    usable = session.counts if detector.count_missing else session.counts & (codes != 0)
    t_all = session.t_us
    button = session.condition is Mode.BUTTON
    outcomes: list[PageOutcome] = []
    t0 = session.first_show_us
    for page in range(1, session.pages + 1):
        if t0 > session.end_us:
            break
        if button:
            index = page - 1
            ends_us = session.presses_us[index] if index < len(session.presses_us) else None
        else:
            ends_us = t0 + session.timeouts_us[page - 1]
        lo = int(np.searchsorted(t_all, t0, "left"))
        hi = len(t_all) if ends_us is None else int(np.searchsorted(t_all, ends_us, "left"))
        picked = np.flatnonzero(usable[lo:hi]) + lo
        ts = t_all[picked]
        page_codes = codes[picked]
        outcome = PageOutcome(page, t0)
        engaged = _first(
            ts,
            t0,
            page_codes == 1,
            window_us=w_e,
            tau=params.tau_e,
            min_samples=min_samples,
            start=0,
        )
        if engaged is not None:
            outcome.engaged_us = int(ts[engaged])
            done = _first(
                ts,
                t0,
                page_codes == 2,
                window_us=w_d,
                tau=params.tau_d,
                min_samples=min_samples,
                start=engaged + 1,
            )
            if done is not None:
                outcome.completion_us = int(ts[done])
        outcomes.append(outcome)
        if button:
            if ends_us is None:
                break
            outcome.advanced_us, outcome.reason = ends_us, Reason.BUTTON
        elif outcome.completion_us is not None:
            outcome.advanced_us, outcome.reason = outcome.completion_us, Reason.GAZE
        elif ends_us is not None and ends_us <= session.end_us:
            outcome.advanced_us, outcome.reason = ends_us, Reason.TIMEOUT
        else:
            break  # unfinished when the recording ends
        if page < session.pages:
            t0 = outcome.advanced_us + session.gaps_us[page - 1]
    return outcomes


def _first(
    ts: Ints, t0: int, hits: Bools, *, window_us: int, tau: float, min_samples: int, start: int
) -> int | None:
    """The first sample index >= ``start`` whose window share of ``hits`` exceeds ``tau``
    (with a full window since ``t0`` and at least ``min_samples`` samples)."""
    if start >= len(ts):
        return None
    tail = ts[start:]
    # Window of sample j: page samples i <= j with t_i > t_j - W (by index: a later sample
    # with the same time is not yet appended).
    first_in = np.searchsorted(ts, tail - window_us, "right")
    index = np.arange(start, len(ts))
    total = index + 1 - first_in
    prefix = np.concatenate(([0], np.cumsum(hits, dtype=np.int64)))
    inside = prefix[index + 1] - prefix[first_in]
    ok = (tail - t0 >= window_us) & (total >= min_samples)
    # total >= 1: a sample's window holds at least itself. The same float division as the core.
    found = np.flatnonzero(ok & (inside / total > tau))
    return None if len(found) == 0 else start + int(found[0])


@dataclass(frozen=True, slots=True)
class Tally:
    """One point on one session: turns with a ground truth, those on time, and the
    absolute latencies of the completions."""

    evaluated: int
    on_time: int
    latency_sum_us: int
    completions: int


@dataclass(frozen=True, slots=True)
class Score:
    """How well one point does over a set of sessions."""

    params: Params
    evaluated: int
    on_time: int
    mean_abs_latency_s: float | None

    @property
    def accuracy(self) -> float:
        """The share of evaluated turns completed on time."""
        return self.on_time / self.evaluated if self.evaluated else 0.0

    def key(self) -> tuple[float, float]:
        """Sort key: higher accuracy first, then lower mean absolute latency."""
        latency = math.inf if self.mean_abs_latency_s is None else self.mean_abs_latency_s
        return (-self.accuracy, latency)


def replay_outcomes(session: Session, params: Params) -> list[PageOutcome]:
    """The page outcomes of a replay of the session with ``params`` over its configuration:
    the exact path, any detector kind."""
    config = session.recording.config([*session.overrides, *params.overrides()])
    return replay_recording(session.recording, config).outcomes


def tally(
    params: Params,
    session: Session,
    codes: npt.NDArray[np.int8],
    *,
    early_us: int,
    late_us: int,
) -> Tally:
    """Score ``params`` on one paper session, by the fast path (:func:`evaluate`)."""
    outcomes = evaluate(session, codes, params)
    return score_outcomes(outcomes, session, early_us=early_us, late_us=late_us)


def tally_exact(params: Params, session: Session, *, early_us: int, late_us: int) -> Tally:
    """Score ``params`` on one session by a replay (:func:`replay_outcomes`)."""
    outcomes = replay_outcomes(session, params)
    return score_outcomes(outcomes, session, early_us=early_us, late_us=late_us)


def score_outcomes(
    outcomes: Iterable[PageOutcome], session: Session, *, early_us: int, late_us: int
) -> Tally:
    """Score one session's page outcomes against its truth. Every turn with a ground truth
    counts, also one never reached before the recording ends (it is not on time): all
    points share one denominator."""
    evaluated = sum(1 for page in session.truth_us if page < session.pages)
    on_time = latency_sum = completions = 0
    for outcome in outcomes:
        truth = session.truth_us.get(outcome.page)
        if truth is None or outcome.page == session.pages or outcome.completion_us is None:
            continue
        if outcome.advanced_us is None:
            continue
        latency = outcome.completion_us - truth
        latency_sum += abs(latency)
        completions += 1
        on_time += -early_us <= latency <= late_us
    return Tally(evaluated, on_time, latency_sum, completions)


def pooled(params: Params, tallies: Iterable[Tally]) -> Score:
    """One score from the tallies of several sessions (their turns pooled)."""
    items = list(tallies)
    completions = sum(t.completions for t in items)
    latency = sum(t.latency_sum_us for t in items) / completions / 1e6 if completions else None
    return Score(params, sum(t.evaluated for t in items), sum(t.on_time for t in items), latency)


def tally_table(
    points: Sequence[Params],
    sessions: Sequence[Session],
    *,
    early_us: int,
    late_us: int,
    progress: Callable[[int], None] | None = None,
) -> dict[Params, list[Tally]]:
    """Each point's tally on each session (paper: labels made once per N; adaptive: a
    replay per point and session)."""
    tallies = Tallier(sessions, early_us, late_us)
    table: dict[Params, list[Tally]] = {}
    for done, params in enumerate(points, start=1):
        table[params] = tallies(params)
        if progress is not None:
            progress(done)
    return table


class Tallier:
    """A point's tallies on every session: paper sessions with the labels made once per N,
    adaptive ones by a replay each."""

    def __init__(self, sessions: Sequence[Session], early_us: int, late_us: int) -> None:
        self._exact = detector_kind(sessions) == "adaptive"
        self._sessions = sessions
        self._early_us, self._late_us = early_us, late_us
        self._by_n: dict[int, list[npt.NDArray[np.int8]]] = {}

    def __call__(self, params: Params) -> list[Tally]:
        if self._exact:
            return [
                tally_exact(params, s, early_us=self._early_us, late_us=self._late_us)
                for s in self._sessions
            ]
        if params.adaptive:
            raise ValueError("the adaptive parameters of a point apply to adaptive sessions only")
        if params.n not in self._by_n:
            self._by_n[params.n] = [labels(s, params.n) for s in self._sessions]
        return [
            tally(params, s, c, early_us=self._early_us, late_us=self._late_us)
            for s, c in zip(self._sessions, self._by_n[params.n], strict=True)
        ]

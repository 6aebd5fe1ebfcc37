"""Parameter search over recordings (``gazed tune``): a fast evaluator equal to the core.

The five parameters are N (smoothing), W_e, W_d, tau_e and tau_d. Labels depend on N
alone, so each session is labelled once per N; every other point of the search then runs
only :func:`evaluate`, which walks the pages as the core does (page k+1 shown its recorded
transition after the advance of page k) but computes each page's window shares for all
its samples at once with prefix sums. It decides exactly what :func:`replay_recording`
decides: the tests check every grid point of a test set.

The objective is the timing-aware accuracy of algorithm.md section 9 against each
session's ground truth (annotations, or the presses of a ``button`` session), ties broken
by the lower mean absolute latency.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from gazed.config import Config
from gazed.config.builders import gaze_mapper
from gazed.core.aoi import Aoi
from gazed.core.metrics import PageOutcome
from gazed.core.pages import Mode, Reason
from gazed.core.timebase import to_us
from gazed.errors import DependencyError, RecordingError
from gazed.record.reader import NEVER_US, Recording

PAPER_N = (1, 3, 5, 10, 15)
PAPER_W_S = (0.5, 1.0, 1.5, 2.0, 3.0)
_CODES = {Aoi.NONE: 0, Aoi.TABLET: 1, Aoi.FACE: 2, Aoi.ELSEWHERE: 3}

Ints = npt.NDArray[np.int64]
Bools = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class Params:
    """One point of the search."""

    n: int
    w_e_s: float
    w_d_s: float
    tau_e: float
    tau_d: float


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

    @property
    def pages(self) -> int:
        """How many pages the scenario has."""
        return len(self.timeouts_us)


def session_of(recording: Recording, truth_us: dict[int, int] | None = None) -> Session:
    """A recording prepared for the search; ground truth ``truth_us``, else the recording's
    own (:meth:`Recording.ground_truth`)."""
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
        config=recording.config(),
        t_us=t,
        counts=np.array([not f.late for f in frames], dtype=np.bool_),
        raw=[(f.yaw_raw, f.pitch_raw, f.eye_m, f.spread_deg) for f in frames],
        first_show_us=NEVER_US if first_shown_us is None else first_shown_us,
        gaps_us=recording.gaps_us(),
        timeouts_us=recording.timeouts_us,
        presses_us=recording.presses_us(),
        end_us=recording.end_us,
        truth_us=truth_us,
    )


def labels(session: Session, n: int) -> npt.NDArray[np.int8]:
    """Each frame's AOI code with smoothing window ``n`` (0 none, 1 tablet, 2 face,
    3 elsewhere)."""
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
    made with ``params.n``)."""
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


def tally(
    params: Params,
    session: Session,
    codes: npt.NDArray[np.int8],
    *,
    early_us: int,
    late_us: int,
) -> Tally:
    """Score ``params`` on one session. Every turn with a ground truth counts, also one
    these parameters never reach before the recording ends (it is not on time): all points
    share one denominator."""
    evaluated = sum(1 for page in session.truth_us if page < session.pages)
    on_time = latency_sum = completions = 0
    for outcome in evaluate(session, codes, params):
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


def grid(
    n: Iterable[int],
    w_e: Iterable[float],
    w_d: Iterable[float],
    tau_e: Iterable[float],
    tau_d: Iterable[float],
) -> list[Params]:
    """Every combination, N varying slowest (labels are made once per N)."""
    return [Params(*p) for p in itertools.product(n, w_e, w_d, tau_e, tau_d)]


def tally_table(
    points: Sequence[Params],
    sessions: Sequence[Session],
    *,
    early_us: int,
    late_us: int,
    progress: Callable[[int], None] | None = None,
) -> dict[Params, list[Tally]]:
    """Each point's tally on each session (labels made once per N)."""
    tallies = _Tallier(sessions, early_us, late_us)
    table: dict[Params, list[Tally]] = {}
    for done, params in enumerate(points, start=1):
        table[params] = tallies(params)
        if progress is not None:
            progress(done)
    return table


class _Tallier:
    """A point's tallies on every session, with the labels made once per N."""

    def __init__(self, sessions: Sequence[Session], early_us: int, late_us: int) -> None:
        self._sessions = sessions
        self._early_us, self._late_us = early_us, late_us
        self._by_n: dict[int, list[npt.NDArray[np.int8]]] = {}

    def __call__(self, params: Params) -> list[Tally]:
        if params.n not in self._by_n:
            self._by_n[params.n] = [labels(s, params.n) for s in self._sessions]
        return [
            tally(params, s, c, early_us=self._early_us, late_us=self._late_us)
            for s, c in zip(self._sessions, self._by_n[params.n], strict=True)
        ]


def rank(table: dict[Params, list[Tally]], subset: Iterable[int]) -> list[Score]:
    """The points ranked on a subset of the sessions (by index), best first."""
    chosen = list(subset)
    scores = [pooled(p, (tallies[i] for i in chosen)) for p, tallies in table.items()]
    return sorted(scores, key=Score.key)


@dataclass(frozen=True, slots=True)
class HeldOut:
    """Leave-one-participant-out: the point chosen without a participant, scored on them."""

    participant: str
    chosen: Params
    held_out: Score


def leave_one_participant_out(
    table: dict[Params, list[Tally]], sessions: Sequence[Session]
) -> list[HeldOut]:
    """For each participant, the best point on everyone else, and how it does on them."""
    folds = []
    for who in sorted({s.participant for s in sessions}):
        train = [i for i, s in enumerate(sessions) if s.participant != who]
        test = [i for i, s in enumerate(sessions) if s.participant == who]
        if not train:
            continue
        chosen = rank(table, train)[0].params
        folds.append(HeldOut(who, chosen, pooled(chosen, (table[chosen][i] for i in test))))
    return folds


def bayesian(
    sessions: Sequence[Session],
    trials: int,
    *,
    early_us: int,
    late_us: int,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
) -> dict[Params, list[Tally]]:
    """A Bayesian search (optuna's TPE) over all five parameters, continuous windows and
    thresholds: N in [1, 15], W in [0.3, 3] s (10 ms steps), tau in [0.1, 0.9]."""
    try:
        import optuna
    except ImportError:
        raise DependencyError("--trials needs optuna: pip install 'gazed[tune]'") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    tallies_of = _Tallier(sessions, early_us, late_us)
    table: dict[Params, list[Tally]] = {}

    def objective(trial: Any) -> float:
        params = Params(
            trial.suggest_int("n", 1, 15),
            trial.suggest_float("w_e", 0.3, 3.0, step=0.01),
            trial.suggest_float("w_d", 0.3, 3.0, step=0.01),
            trial.suggest_float("tau_e", 0.1, 0.9, step=0.01),
            trial.suggest_float("tau_d", 0.1, 0.9, step=0.01),
        )
        tallies = table[params] = tallies_of(params)
        result = pooled(params, tallies)
        if progress is not None:
            progress(len(table))
        latency = result.mean_abs_latency_s if result.mean_abs_latency_s is not None else 10.0
        # Accuracy first; the latency only breaks near-ties (a second costs 0.1 %).
        return result.accuracy - 1e-3 * latency

    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=seed))
    study.optimize(objective, n_trials=trials)
    return table

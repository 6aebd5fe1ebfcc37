"""Choosing the points of ``gazed tune``: the grid, the Bayesian search, the ranking, and
leave-one-participant-out. Scoring one point is :mod:`gazed.study.tuning`'s."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from gazed.errors import DependencyError
from gazed.study.tuning import (
    ADAPTIVE,
    Params,
    Score,
    Session,
    Tallier,
    Tally,
    detector_kind,
    pooled,
)


def grid(
    n: Iterable[int],
    w_e: Iterable[float],
    w_d: Iterable[float],
    tau_e: Iterable[float],
    tau_d: Iterable[float],
    *,
    adaptive: Mapping[str, Iterable[float]] | None = None,
) -> list[Params]:
    """Every combination, N varying slowest (labels are made once per N); ``adaptive``
    gives values for some of the :data:`ADAPTIVE` keys (an adaptive point)."""
    given = dict(adaptive or {})
    unknown = sorted(set(given) - {k.key for k in ADAPTIVE})
    if unknown:
        raise ValueError(f"grid: not adaptive parameters: {', '.join(unknown)}")
    keys = [k.key for k in ADAPTIVE if k.key in given]
    extras = [
        tuple(zip(keys, values, strict=True))
        for values in itertools.product(*(given[k] for k in keys))
    ]
    return [
        Params(*base, adaptive=extra)
        for base in itertools.product(n, w_e, w_d, tau_e, tau_d)
        for extra in extras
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


def optuna_module() -> Any:
    """optuna, for ``--trials``; without it, the one line that says how to get it (asked
    before any work, so that nobody waits for a grid and then learns it)."""
    try:
        import optuna
    except ImportError:
        raise DependencyError(
            "--trials needs optuna, the tune extra: pip install 'gazed[tune]' (or leave "
            "out --trials: the grid alone)"
        ) from None
    return optuna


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
    thresholds: N in [1, 15], W in [0.3, 3] s (10 ms steps), tau in [0.1, 0.9]; for
    adaptive sessions also over the :data:`ADAPTIVE` parameters, in their ranges."""
    optuna = optuna_module()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    tallies_of = Tallier(sessions, early_us, late_us)
    knobs = ADAPTIVE if detector_kind(sessions) == "adaptive" else ()
    table: dict[Params, list[Tally]] = {}

    def objective(trial: Any) -> float:
        params = Params(
            trial.suggest_int("n", 1, 15),
            trial.suggest_float("w_e", 0.3, 3.0, step=0.01),
            trial.suggest_float("w_d", 0.3, 3.0, step=0.01),
            trial.suggest_float("tau_e", 0.1, 0.9, step=0.01),
            trial.suggest_float("tau_d", 0.1, 0.9, step=0.01),
            tuple((k.key, trial.suggest_float(k.key, k.low, k.high, step=k.step)) for k in knobs),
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

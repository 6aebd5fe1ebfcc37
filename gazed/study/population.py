"""A simulated population of participants, and the paper's and the adaptive detector's
figures on it side by side (``gazed simulate --population N``).

Each participant is drawn from the population's seed and their index alone, and runs once
per detector kind with the same seeds, as drawn and without bias (docs/simulation.md,
"A population", says the rest).
"""

from __future__ import annotations

import dataclasses
import random
import statistics
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from gazed.config import Config
from gazed.core.metrics import page_outcomes, success, timing_accuracy
from gazed.core.pages import Reason
from gazed.core.timebase import to_us
from gazed.study.participant import Profile
from gazed.study.simulate import Camera, simulate_session

KINDS = ("paper", "adaptive")
SESSIONS_PER_MEMBER = 2 * len(KINDS)
"""Each member runs as drawn and without bias, with each detector kind."""
MAX_PARTICIPANTS = 100_000
"""The most participants one report runs, over all its draws."""
MAX_SEEDS = 1000
"""The most draws (``--seeds``) one report pools."""
MAX_BIAS_SCALE = 4.0
"""The largest ``--bias-scale``: biases stay below 90 degrees."""
POPULATION_SPEECH_S = 2.0
"""How long the robot speaks before each page, unless told: a short transition sentence."""

GLASSES_SHARE = 0.3
"""Share of participants who wear glasses."""
BIAS_PITCH_MAX_DEG = 12.0
"""Largest pitch bias without glasses; each person's is uniform in [0, this], either sign."""
BIAS_YAW_MAX_DEG = 6.0
"""Largest yaw bias without glasses (the model errs less across than up and down)."""
GLASSES_BIAS = 1.5
"""Glasses scale both biases..."""
GLASSES_NOISE_DEG = 2.0
"""...and add this to the per-frame noise."""
NOISE_DEG = (5.5, 9.0)
"""Per-frame noise, uniform (the paper's hit rates of 40 to 50 % are about 7.5)."""
RARE_LOOKBACK_SHARE = 0.15
"""Share of readers who seldom look back; a third of them never do."""
TABLET_LISTENER_SHARE = 0.1
"""Share of participants who mostly keep reading while the robot speaks."""
SOMEONE_ELSE_SHARE = 0.1
"""Share of participants who, on some pages, turn to someone else in the room for the rest
of the page (a share of pages uniform in :data:`SOMEONE_ELSE_PAGES`)."""
SOMEONE_ELSE_PAGES = (0.1, 0.3)

EARLY_S = 1.0
"""Accept a completion this long before the true end of reading..."""
LATE_S = 2.0
"""...and this long after it (algorithm.md 9, the gazed defaults)."""
PREMATURE_S = 1.0
"""A gaze advance more than this before the true end of reading is premature."""


@dataclass(frozen=True, slots=True)
class Member:
    """One participant of a population."""

    index: int
    seed: int
    """The session's seed: the same for both detector kinds and both twins."""
    profile: Profile
    camera: Camera
    glasses: bool

    @property
    def traits(self) -> tuple[str, ...]:
        """The groups the report breaks its figures down by."""
        p = self.profile
        found = []
        if self.glasses:
            found.append("glasses")
        if p.lookback_share < 1.0:
            found.append("rare look-back")
        if p.speech_tablet >= 0.5:
            found.append("reads while the robot speaks")
        if p.elsewhere_share > 0.0:
            found.append("turns to someone else")
        if abs(p.bias_pitch_deg) >= 10.0 or abs(p.bias_yaw_deg) >= 10.0:
            found.append("bias >= 10 deg")
        return tuple(found)


def draw_population(n: int, seed: int = 0, *, bias_scale: float = 1.0) -> list[Member]:
    """``n`` participants drawn from ``seed`` (see docs/simulation.md for every draw), each
    bias multiplied by ``bias_scale`` after it is drawn (so every other draw is the same)."""
    if not 1 <= n <= MAX_PARTICIPANTS:
        raise ValueError(f"a population has 1 to {MAX_PARTICIPANTS} participants, got {n}")
    if not 0.0 <= bias_scale <= MAX_BIAS_SCALE:  # also rejects nan
        raise ValueError(f"bias_scale must be in [0, {MAX_BIAS_SCALE:g}], got {bias_scale}")
    return [_member(index, seed, bias_scale) for index in range(n)]


def _member(index: int, seed: int, bias_scale: float) -> Member:
    # bandit B311: a seeded simulation's draws, not a secret.
    rng = random.Random(f"gazed-population/{seed}/{index}")  # nosec B311
    glasses = rng.random() < GLASSES_SHARE
    scale = bias_scale * (GLASSES_BIAS if glasses else 1.0)
    bias_pitch = scale * rng.uniform(0.0, BIAS_PITCH_MAX_DEG) * rng.choice((-1.0, 1.0))
    bias_yaw = scale * rng.uniform(0.0, BIAS_YAW_MAX_DEG) * rng.choice((-1.0, 1.0))
    noise = rng.uniform(*NOISE_DEG) + (GLASSES_NOISE_DEG if glasses else 0.0)
    reading = rng.uniform(3.0, 7.0)
    lookback_share = 1.0
    if rng.random() < RARE_LOOKBACK_SHARE:
        lookback_share = 0.0 if rng.random() < 1 / 3 else rng.uniform(0.2, 0.6)
    if rng.random() < TABLET_LISTENER_SHARE:
        speech_tablet = rng.uniform(0.5, 0.85)
    else:
        speech_tablet = rng.uniform(0.0, 0.2)
    speech_away = rng.uniform(0.0, 0.15)
    # A stream of its own: the participants drawn before it existed stay the same people.
    # bandit B311: a seeded simulation's draws, not a secret.
    others = random.Random(f"gazed-population/{seed}/{index}/someone-else")  # nosec B311
    elsewhere = 0.0
    if others.random() < SOMEONE_ELSE_SHARE:
        elsewhere = others.uniform(*SOMEONE_ELSE_PAGES)
    profile = Profile(
        reading_s=reading,
        reading_sd_s=0.25 * reading,
        reaction_s=rng.uniform(0.2, 0.6),
        lookback_s=rng.uniform(1.0, 3.0),
        reread_s=rng.uniform(1.0, 2.5),
        noise_deg=noise,
        bias_yaw_deg=bias_yaw,
        bias_pitch_deg=bias_pitch,
        glance_rate_hz=rng.uniform(0.05, 0.3),
        lookback_share=lookback_share,
        speech_tablet=speech_tablet,
        speech_away=speech_away,
        elsewhere_share=elsewhere,
    )
    camera = Camera(
        rate_hz=10.0,
        jitter_ms=5.0,
        drop=0.02,
        face_loss=rng.uniform(0.0, 0.03),
        face_loss_s=rng.uniform(0.2, 1.0),
    )
    return Member(index, rng.randrange(2**32), profile, camera, glasses)


def without_bias(members: Iterable[Member]) -> list[Member]:
    """The same participants with every bias zero, all else equal."""
    return [
        dataclasses.replace(
            m, profile=dataclasses.replace(m.profile, bias_yaw_deg=0.0, bias_pitch_deg=0.0)
        )
        for m in members
    ]


@dataclass(frozen=True, slots=True)
class SessionFigures:
    """One participant's session with one detector kind."""

    turns: int
    successful: int
    evaluated: int
    on_time: int
    premature: int
    """Turns (advances of a page before the last) more than :data:`PREMATURE_S` before the
    true end of reading, whatever advanced them."""
    premature_gaze: int
    """Of those, the ones the detector made (by gaze); the rest are the watchdog's."""
    latencies_us: tuple[int, ...]
    """Completion minus truth of each turn with a completion."""


def run_member(
    config: Config, member: Member, *, pages: int, speech_s: float, check: bool = False
) -> SessionFigures:
    """Run one participant in closed loop with ``config``'s detector (after a calibration
    check with ``check``)."""
    session = simulate_session(
        config,
        profile=member.profile,
        camera=member.camera,
        seed=member.seed,
        pages=pages,
        speech_s=speech_s,
        check=check,
    )
    outcomes = page_outcomes(session.events)
    turns = success(outcomes, pages)
    truth = session.truth_us
    timing = timing_accuracy(
        outcomes, truth, pages=pages, early_us=to_us(EARLY_S), late_us=to_us(LATE_S)
    )
    latencies = tuple(
        o.completion_us - truth[o.page]
        for o in outcomes
        if o.page < pages and o.advanced_us is not None and o.completion_us is not None
    )
    early = [
        o
        for o in outcomes
        if o.page < pages
        and o.advanced_us is not None
        and o.advanced_us < truth[o.page] - to_us(PREMATURE_S)
    ]
    return SessionFigures(
        turns.turns,
        turns.successful,
        timing.evaluated,
        timing.on_time,
        len(early),
        sum(o.reason is Reason.GAZE for o in early),
        latencies,
    )


def kind_figures(sessions: Sequence[SessionFigures]) -> dict[str, Any]:
    """A kind's figures over a population's sessions: rates pooled over turns, and the
    median participant's success rate."""
    turns = sum(s.turns for s in sessions)
    successful = sum(s.successful for s in sessions)
    evaluated = sum(s.evaluated for s in sessions)
    on_time = sum(s.on_time for s in sessions)
    premature = sum(s.premature for s in sessions)
    premature_gaze = sum(s.premature_gaze for s in sessions)
    latencies = [lat for s in sessions for lat in s.latencies_us]
    rates = [s.successful / s.turns for s in sessions if s.turns]
    return {
        "turns": turns,
        "successful": successful,
        "success": _ratio(successful, turns),
        "success_median": statistics.median(rates) if rates else None,
        "on_time": on_time,
        "timing_accuracy": _ratio(on_time, evaluated),
        "premature": premature,
        "premature_rate": _ratio(premature, turns),
        "premature_gaze": premature_gaze,
        "premature_gaze_rate": _ratio(premature_gaze, turns),
        "mean_latency_s": sum(latencies) / len(latencies) / 1e6 if latencies else None,
    }


Runs = dict[str, dict[str, list[SessionFigures]]]
"""Population (``biased``, ``unbiased``) -> detector kind -> one session per member."""


@dataclass(frozen=True, slots=True)
class Draw:
    """One population drawn from one seed, every member run with both kinds, as drawn and
    without bias."""

    seed: int
    members: list[Member]
    runs: Runs


def run_draw(
    config: Config,
    n: int,
    seed: int,
    *,
    pages: int,
    speech_s: float,
    bias_scale: float = 1.0,
    check: bool = False,
    ran: Callable[[], None] | None = None,
) -> Draw:
    """Draw ``n`` participants from ``seed`` and run each twin with each kind; every
    session of one member has the member's seed, so the kinds see the same people.
    ``ran`` is called after each session."""
    members = draw_population(n, seed, bias_scale=bias_scale)
    configs = {kind: _with_kind(config, kind) for kind in KINDS}
    twins = {"biased": members, "unbiased": without_bias(members)}

    def run(c: Config, member: Member) -> SessionFigures:
        figures = run_member(c, member, pages=pages, speech_s=speech_s, check=check)
        if ran is not None:
            ran()
        return figures

    runs = {
        name: {kind: [run(c, m) for m in people] for kind, c in configs.items()}
        for name, people in twins.items()
    }
    return Draw(seed, members, runs)


def summary(members: Sequence[Member], runs: Runs) -> dict[str, Any]:
    """The figures of a set of members (one draw, or several pooled): per population and
    kind, the issue's targets, who does worse under adaptive, and success by group."""
    populations = {
        name: {kind: kind_figures(sessions) for kind, sessions in by_kind.items()}
        for name, by_kind in runs.items()
    }
    groups: dict[str, dict[str, Any]] = {}
    for trait in sorted({t for m in members for t in m.traits}):
        chosen = [i for i, m in enumerate(members) if trait in m.traits]
        groups[trait] = {"participants": len(chosen)} | {
            kind: _ratio(
                sum(runs["biased"][kind][i].successful for i in chosen),
                sum(runs["biased"][kind][i].turns for i in chosen),
            )
            for kind in KINDS
        }
    worse = {
        name: sum(
            a.successful < p.successful
            for p, a in zip(by_kind["paper"], by_kind["adaptive"], strict=True)
        )
        for name, by_kind in runs.items()
    }
    return {
        "populations": populations,
        "targets": _targets(populations),
        "adaptive_worse": worse,
        "groups": groups,
    }


def population_report(
    config: Config,
    n: int,
    *,
    seed: int = 0,
    seeds: int = 1,
    pages: int = 7,
    speech_s: float = POPULATION_SPEECH_S,
    bias_scale: float = 1.0,
    check: bool = False,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """The side-by-side report of ``gazed simulate --population N``: ``seeds`` populations
    of ``n`` drawn from the seeds ``seed``, ``seed + 1``, ... Its figures pool every draw's
    participants; ``draws`` holds each draw's own, and ``spread`` each target figure's
    smallest and largest value over the draws, so a reader sees how much one draw of
    ``n`` people can differ from another. ``bias_scale`` multiplies every drawn bias;
    ``check`` starts every session with a calibration check; ``progress`` is told the
    sessions run so far (of ``SESSIONS_PER_MEMBER * n * seeds``)."""
    if not 1 <= seeds <= MAX_SEEDS:
        raise ValueError(f"seeds: 1 to {MAX_SEEDS} draws, got {seeds}")
    if n * seeds > MAX_PARTICIPANTS:
        raise ValueError(
            f"a report runs at most {MAX_PARTICIPANTS} participants, got {n} x {seeds} seeds"
        )
    done = 0

    def ran() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done)

    draws = [
        run_draw(
            config,
            n,
            s,
            pages=pages,
            speech_s=speech_s,
            bias_scale=bias_scale,
            check=check,
            ran=ran,
        )
        for s in range(seed, seed + seeds)
    ]
    members = [m for d in draws for m in d.members]
    runs = {
        name: {kind: [f for d in draws for f in d.runs[name][kind]] for kind in KINDS}
        for name in draws[0].runs
    }
    each = [{"seed": d.seed, **summary(d.members, d.runs)} for d in draws]
    spread: dict[str, list[float] | None] = {}
    for key in each[0]["targets"]:
        values = [d["targets"][key] for d in each if d["targets"][key] is not None]
        spread[key] = [min(values), max(values)] if values else None
    return {
        "participants": n,
        "seed": seed,
        "seeds": seeds,
        "pages": pages,
        "speech_s": speech_s,
        "bias_scale": bias_scale,
        "check": check,
        "accept_s": [-EARLY_S, LATE_S],
        "premature_s": PREMATURE_S,
        **summary(members, runs),
        "spread": spread,
        "draws": each,
    }


def _targets(populations: dict[str, dict[str, dict[str, Any]]]) -> dict[str, float | None]:
    """The issue's figures: what adaptive recovers of the paper's no-bias success on the
    biased population, what the bias costs the paper (a share of its successful turns),
    adaptive minus paper without bias (points), and adaptive's premature rate minus the
    paper's (points) on each population."""
    biased, unbiased = populations["biased"], populations["unbiased"]
    reference = unbiased["paper"]["success"]
    paper_biased = biased["paper"]["success"]
    adaptive_biased = biased["adaptive"]["success"]

    def points(a: float | None, b: float | None) -> float | None:
        return None if a is None or b is None else 100.0 * (a - b)

    return {
        "adaptive_recovers": (
            None if not reference or adaptive_biased is None else adaptive_biased / reference
        ),
        "bias_costs_paper": (
            None if not reference or paper_biased is None else 1.0 - paper_biased / reference
        ),
        "unbiased_adaptive_minus_paper_points": points(unbiased["adaptive"]["success"], reference),
        "premature_biased_adaptive_minus_paper_points": points(
            biased["adaptive"]["premature_rate"], biased["paper"]["premature_rate"]
        ),
        "premature_unbiased_adaptive_minus_paper_points": points(
            unbiased["adaptive"]["premature_rate"], unbiased["paper"]["premature_rate"]
        ),
    }


def _with_kind(config: Config, kind: str) -> Config:
    return dataclasses.replace(config, detector=dataclasses.replace(config.detector, kind=kind))


def _ratio(a: int, b: int) -> float | None:
    return a / b if b else None

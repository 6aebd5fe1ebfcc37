"""``gazed tune`` with ``detector.kind = "adaptive"``: every point scored exactly, by a replay,
the adaptive parameters in the grid and the Bayesian search, the CLI, and a mix of kinds."""

from __future__ import annotations

import json
import tomllib
from collections.abc import Iterable, Sequence
from pathlib import Path

import pytest

from gazed.config import load_config
from gazed.config.sections import section_keys
from gazed.core.metrics import PageOutcome
from gazed.core.timebase import to_us
from gazed.record.offline import write_recording
from gazed.record.reader import Recording, read_recording
from gazed.study.participant import Profile
from gazed.study.replay import replay_recording
from gazed.study.search import grid
from gazed.study.simulate import Camera, simulate_session
from gazed.study.tuning import (
    ADAPTIVE,
    Params,
    Session,
    Tally,
    labels,
    pooled,
    session_of,
    tally,
    tally_exact,
    tally_table,
)
from tests.support.cli import run_cli
from tests.support.recordings import as_overrides, simulated_recordings

EARLY, LATE = to_us(1.0), to_us(2.0)

BIASED = [
    (Profile(reading_s=4.0, bias_pitch_deg=9.0), Camera(jitter_ms=8, drop=0.05, face_loss=0.02)),
    (
        Profile(reading_s=5.0, bias_yaw_deg=-6.0, bias_pitch_deg=-8.0, speech_tablet=0.3),
        Camera(rate_hz=12.0),
    ),
    (
        Profile(reading_s=3.5, bias_pitch_deg=12.0, noise_deg=10.0, speech_away=0.2),
        Camera(rate_hz=8.0, face_loss=0.05),
    ),
    (Profile(reading_s=6.0, bias_yaw_deg=5.0, lookback_share=0.7), Camera(jitter_ms=15)),
]
"""Participants with a per-person bias, some who read on or look away while the robot
speaks, one who seldom looks back."""

ADAPTIVE_SET = ['detector.kind="adaptive"']
ONE_POINT = ("--n", "3", "--w-e", "1", "--w-d", "1")
"""Options that leave one point of the paper's parameters."""


def adaptive_recordings(root: Path, count: int = len(BIASED)) -> list[Path]:
    """``count`` simulated adaptive sessions with robot speech before every page."""
    config = load_config(overrides=ADAPTIVE_SET)
    folders = []
    for i in range(count):
        profile, camera = BIASED[i % len(BIASED)]
        simulated = simulate_session(config, profile=profile, camera=camera, seed=i, speech_s=1.5)
        folders.append(write_recording(root, f"a{i:03d}", config, simulated, participant=f"q{i}"))
    return folders


@pytest.fixture(scope="module")
def adaptive_set(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return adaptive_recordings(tmp_path_factory.mktemp("adaptive"))


def reference(outcomes: Iterable[PageOutcome], truth_us: dict[int, int], pages: int) -> Tally:
    """The score of a session's outcomes from its definition: the denominator is every turn
    with a truth (the last page is no turn); a completion counts if its page advanced."""
    on_time = latency_sum = completions = 0
    for outcome in outcomes:
        truth = truth_us.get(outcome.page)
        if truth is None or outcome.page >= pages:
            continue
        if outcome.completion_us is None or outcome.advanced_us is None:
            continue
        latency = outcome.completion_us - truth
        latency_sum += abs(latency)
        completions += 1
        on_time += -EARLY <= latency <= LATE
    evaluated = sum(1 for page in truth_us if page < pages)
    return Tally(evaluated, on_time, latency_sum, completions)


def replayed(recording: Recording, params: Params, *extra: str) -> list[PageOutcome]:
    config = recording.config([*extra, *as_overrides(params)])
    return replay_recording(recording, config).outcomes


def sessions_of(folders: Sequence[Path], *overrides: str) -> list[Session]:
    return [session_of(read_recording(f), overrides=overrides) for f in folders]


def test_every_grid_point_tallies_as_its_replay_scores(adaptive_set: list[Path]) -> None:
    points = grid(
        (1, 5),
        (1.0,),
        (1.0,),
        (0.4,),
        (0.3, 0.5),
        adaptive={"sigma_deg": (3.0, 8.0, 16.0), "tablet_span_s": (1.0, 3.0)},
    )
    assert len(points) == 2 * 2 * 3 * 2
    sessions = sessions_of(adaptive_set)
    table = tally_table(points, sessions, early_us=EARLY, late_us=LATE)
    differs = 0
    for i, (session, folder) in enumerate(zip(sessions, adaptive_set, strict=True)):
        recording = read_recording(folder)
        assert recording.says_us(), "the sessions have speech anchors"
        by_adaptive: dict[Params, set[str]] = {}
        for params in points:
            outcomes = replayed(recording, params)
            expected = reference(outcomes, session.truth_us, recording.pages)
            assert table[params][i] == expected, (folder.name, params)
            paper_part = Params(params.n, params.w_e_s, params.w_d_s, params.tau_e, params.tau_d)
            by_adaptive.setdefault(paper_part, set()).add(repr(outcomes))
        differs += sum(len(seen) > 1 for seen in by_adaptive.values())
    # The adaptive parameters reach the replay: they change decisions.
    assert differs > 0
    assert all(t.evaluated == 6 for tallies in table.values() for t in tallies)


@pytest.mark.parametrize(
    "overrides", [(), ("scenario.timeout_s=5.0", "detector.min_samples=4")], ids=["as run", "set"]
)
def test_a_paper_session_scores_the_same_by_both_paths(
    tmp_path: Path, overrides: tuple[str, ...]
) -> None:
    (folder,) = simulated_recordings(tmp_path, count=1)
    (session,) = sessions_of([folder], *overrides)
    assert not session.exact
    for params in grid((1, 3), (0.5, 1.0), (1.0, 2.0), (0.4,), (0.5,)):
        fast = tally(params, session, labels(session, params.n), early_us=EARLY, late_us=LATE)
        assert fast == tally_exact(params, session, early_us=EARLY, late_us=LATE)
        outcomes = replayed(session.recording, params, *overrides)
        assert fast == reference(outcomes, session.truth_us, 7)


def test_a_paper_recording_is_tuned_as_adaptive_with_set(tmp_path: Path) -> None:
    folders = simulated_recordings(tmp_path, count=2)
    sessions = sessions_of(folders, *ADAPTIVE_SET)
    assert all(s.exact for s in sessions)
    with pytest.raises(ValueError, match="no labels ahead"):
        labels(sessions[0], 3)
    params = Params(3, 1.0, 1.0, 0.4, 0.5, (("sigma_deg", 5.0),))
    for session, folder in zip(sessions, folders, strict=True):
        recording = read_recording(folder)
        outcomes = replayed(recording, params, *ADAPTIVE_SET)
        expected = reference(outcomes, session.truth_us, recording.pages)
        assert tally_exact(params, session, early_us=EARLY, late_us=LATE) == expected
    # A paper tune refuses an adaptive point rather than ignore its adaptive parameters.
    with pytest.raises(ValueError, match="adaptive sessions only"):
        tally_table([params], sessions_of(folders), early_us=EARLY, late_us=LATE)


def test_the_grid_covers_the_adaptive_keys() -> None:
    # Every adaptive key of the search is a key of [adaptive], and its range passes its check.
    keys = section_keys("adaptive")
    for knob in ADAPTIVE:
        assert knob.key in keys
        load_config(
            overrides=[f"adaptive.{knob.key}={knob.low}", f"adaptive.{knob.key}={knob.high}"]
        )
    points = grid(
        (3,),
        (1.0,),
        (1.0,),
        (0.4,),
        (0.5,),
        adaptive={
            "tablet_span_s": (1.0, 2.0),
            "sigma_deg": (4.0, 8.0, 12.0),
        },
    )
    assert [dict(p.adaptive) for p in points][:2] == [
        {"sigma_deg": 4.0, "tablet_span_s": 1.0},
        {"sigma_deg": 4.0, "tablet_span_s": 2.0},
    ]
    assert len(set(points)) == 6
    assert grid((3,), (1.0,), (1.0,), (0.4,), (0.5,)) == [Params(3, 1.0, 1.0, 0.4, 0.5)]
    with pytest.raises(ValueError, match="not adaptive parameters: pool"):
        grid((3,), (1.0,), (1.0,), (0.4,), (0.5,), adaptive={"pool": (10,)})
    with pytest.raises(ValueError, match="in that order"):
        Params(3, 1.0, 1.0, 0.4, 0.5, (("tablet_span_s", 1.0), ("sigma_deg", 4.0)))


def test_the_bayesian_search_covers_the_adaptive_keys(adaptive_set: list[Path]) -> None:
    pytest.importorskip("optuna", reason="--trials needs optuna (pip install 'gazed[tune]')")
    from gazed.study.search import bayesian

    sessions = sessions_of(adaptive_set[:2])
    table = bayesian(sessions, 12, early_us=EARLY, late_us=LATE, seed=2)
    assert len(table) >= 10
    for knob in ADAPTIVE:
        values = {dict(p.adaptive)[knob.key] for p in table}
        assert len(values) >= 5, knob.key
        assert all(knob.low <= v <= knob.high for v in values), knob.key
    params, tallies = next(iter(table.items()))
    for session, got in zip(sessions, tallies, strict=True):
        outcomes = replayed(session.recording, params)
        assert got == reference(outcomes, session.truth_us, session.pages)
    # A paper search stays what it was: no adaptive parameters.
    paper = bayesian(
        sessions_of(adaptive_set[:1], 'detector.kind="paper"'), 3, early_us=EARLY, late_us=LATE
    )
    assert all(not p.adaptive for p in paper)


def test_tune_over_adaptive_recordings(adaptive_set: list[Path]) -> None:
    root = adaptive_set[0].parent
    result = run_cli(
        "tune", root, *ONE_POINT, "--sigma-deg", "4,8,12", "--tablet-span-s", "1,2.5,4"
    )
    assert result.code == 0, result.err
    assert "4 sessions, 9 points" in result.out
    assert "every point replays the 4 sessions" in result.err
    header = next(line for line in result.out.splitlines() if line.lstrip().startswith("rank"))
    assert header.split()[6:11] == ["sigma", "bias", "span", "lag", "from"]
    snippet = result.out[result.out.index("# gazed tune") :]
    best = tomllib.loads(snippet)
    assert best["detector"]["kind"] == "adaptive"
    assert sorted(best["adaptive"]) == sorted(k.key for k in ADAPTIVE)
    assert best["adaptive"]["sigma_deg"] in (4.0, 8.0, 12.0)
    assert best["adaptive"]["tablet_span_s"] in (1.0, 2.5, 4.0)
    # The snippet, applied to the recordings, scores what the ranking says it does.
    applied = [
        f"{section}.{key}={value!r}".replace("'", '"')
        for section, table in best.items()
        for key, value in table.items()
    ]
    sessions = sessions_of(adaptive_set)
    tallies = [
        reference(
            replay_recording(s.recording, s.recording.config(applied)).outcomes, s.truth_us, s.pages
        )
        for s in sessions
    ]
    scored = pooled(Params(3, 1.0, 1.0, 0.4, 0.5), tallies)
    assert f"accuracy {100 * scored.accuracy:.1f} %" in snippet
    as_json = run_cli("tune", root, *ONE_POINT, "--json")
    assert as_json.code == 0, as_json.err
    (only,) = json.loads(as_json.out)["ranked"]
    assert {k.key for k in ADAPTIVE} <= set(only)
    assert only["sigma_deg"] == load_config().adaptive.sigma_deg
    bad = run_cli("tune", root, *ONE_POINT, "--sigma-deg", "0.2")
    assert bad.code == 2
    assert bad.err.count("\n") == 1
    assert "--sigma-deg 0.2: must be a number in" in bad.err


def test_tune_over_paper_recordings_made_adaptive_by_set(tmp_path: Path) -> None:
    simulated_recordings(tmp_path / "recs", count=2)
    args = ("tune", tmp_path / "recs", *ONE_POINT, "--json")
    (paper,) = json.loads(run_cli(*args).out)["ranked"]
    assert set(paper) == {
        "n",
        "w_e",
        "w_d",
        "tau_e",
        "tau_d",
        "accuracy",
        "on_time",
        "evaluated",
        "mean_abs_latency_s",
    }
    made = run_cli(*args, "--set", "detector.kind=adaptive", "--bias-sd-deg", "2,6")
    assert made.code == 0, made.err
    ranked = json.loads(made.out)["ranked"]
    assert sorted(r["bias_sd_deg"] for r in ranked) == [2.0, 6.0]
    refused = run_cli(*args, "--sigma-deg", "4")
    assert refused.code == 2
    assert "--sigma-deg" in refused.err
    assert "adaptive" in refused.err


def test_a_mix_of_kinds_is_one_clear_error(tmp_path: Path, adaptive_set: list[Path]) -> None:
    simulated_recordings(tmp_path, count=2)
    result = run_cli("tune", tmp_path, adaptive_set[0], *ONE_POINT)
    assert result.code == 2
    assert result.err.count("\n") == 1
    assert "mix detector kinds (adaptive: a000; paper: s000, s001)" in result.err
    assert "--set detector.kind=" in result.err
    together = run_cli(
        "tune", tmp_path, adaptive_set[0], *ONE_POINT, "--set", "detector.kind=paper"
    )
    assert together.code == 0, together.err
    assert "3 sessions, 1 points" in together.out

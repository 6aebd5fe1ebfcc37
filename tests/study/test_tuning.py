"""The search's fast evaluator against the core, on every grid point of a test set; and the
search itself on simulated recordings."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from gazed.config import load_config
from gazed.core.metrics import page_outcomes
from gazed.core.pages import Mode, PageAdvanced
from gazed.core.timebase import to_us
from gazed.record.offline import write_recording
from gazed.record.reader import read_recording
from gazed.study.replay import replay_recording
from gazed.study.search import grid, rank
from gazed.study.simulate import simulate_session
from gazed.study.tuning import (
    Params,
    Score,
    Session,
    evaluate,
    labels,
    pooled,
    session_of,
    tally_table,
)
from tests.support.cli import run_cli
from tests.support.recordings import PROFILES, as_overrides, simulated_recordings


def score(params: Params, sessions: list[Session], *, early_us: int, late_us: int) -> Score:
    """``params`` scored over ``sessions``, their turns pooled."""
    table = tally_table([params], sessions, early_us=early_us, late_us=late_us)
    return pooled(params, table[params])


@pytest.fixture(scope="module")
def test_set(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return simulated_recordings(tmp_path_factory.mktemp("sim"))


def test_a_simulated_recording_replays_as_it_was_simulated(tmp_path: Path) -> None:
    config = load_config(overrides=["scenario.transition_s=0.7"])
    simulated = simulate_session(config, profile=PROFILES[0][0], camera=PROFILES[0][1], seed=3)
    folder = write_recording(tmp_path, "one", config, simulated, participant="p")
    recording = read_recording(folder)
    assert replay_recording(recording, recording.config()).events == simulated.events


def test_the_evaluator_is_the_core_on_every_grid_point(test_set: list[Path]) -> None:
    points = grid((1, 3, 5), (0.5, 1.0, 2.0), (0.5, 1.5), (0.3, 0.5), (0.4, 0.6))
    checked = 0
    for folder in test_set:
        recording = read_recording(folder)
        session = session_of(recording)
        by_n = {n: labels(session, n) for n in (1, 3, 5)}
        for params in points:
            config = recording.config(as_overrides(params))
            core = page_outcomes(replay_recording(recording, config).events)
            assert evaluate(session, by_n[params.n], params) == core, (folder.name, params)
            checked += 1
    assert checked == len(points) * len(test_set)


def test_the_generating_parameters_beat_a_bad_point(tmp_path: Path) -> None:
    sessions = [session_of(read_recording(f)) for f in simulated_recordings(tmp_path, count=6)]
    paper = Params(3, 1.0, 1.0, 0.4, 0.5)
    bad = Params(15, 3.0, 3.0, 0.7, 0.7)  # W_d longer than a look back: never completes
    early, late = to_us(1.0), to_us(2.0)
    good_score = score(paper, sessions, early_us=early, late_us=late)
    bad_score = score(bad, sessions, early_us=early, late_us=late)
    assert good_score.evaluated == bad_score.evaluated > 20
    assert good_score.accuracy > 0.5
    assert bad_score.accuracy < good_score.accuracy
    table = tally_table([bad, paper], sessions, early_us=early, late_us=late)
    ranked = rank(table, range(len(sessions)))
    assert ranked[0].params == paper


def test_tune_prints_a_ranking_a_cross_validation_and_a_snippet(tmp_path: Path) -> None:
    import tomllib

    simulated_recordings(tmp_path / "recs", count=4)
    result = run_cli("tune", tmp_path / "recs", "--n", "1,3", "--w-e", "1", "--w-d", "1,3")
    assert result.code == 0, result.err
    assert "4 sessions, 4 points" in result.out
    assert "leave-one-participant-out:" in result.out
    snippet = result.out[result.out.index("# gazed tune") :]
    best = tomllib.loads(snippet)
    assert best["smoothing"]["window"] == 3
    assert best["detector"]["w_d"] == 1.0
    as_json = run_cli("tune", tmp_path / "recs", "--n", "3", "--w-e", "1", "--w-d", "1", "--json")
    (only,) = json_loads(as_json.out)["ranked"]
    assert (only["n"], only["evaluated"]) == (3, 24)
    assert run_cli("tune", tmp_path / "missing").code == 2
    assert run_cli("tune", tmp_path / "recs", "--tau-e", "1.5").code == 2


def test_the_bayesian_search_explores_and_finds_good_points(tmp_path: Path) -> None:
    pytest.importorskip("optuna", reason="--trials needs optuna (pip install 'gazed[tune]')")
    from gazed.study.search import bayesian

    sessions = [
        session_of(read_recording(f)) for f in simulated_recordings(tmp_path / "recs", count=4)
    ]
    early, late = to_us(1.0), to_us(2.0)
    table = bayesian(sessions, 40, early_us=early, late_us=late, seed=1)
    assert len(table) >= 35  # distinct points, not one point again and again
    assert len({p.n for p in table}) >= 5
    best = max(pooled(p, t).accuracy for p, t in table.items())
    bad = score(Params(15, 3.0, 3.0, 0.9, 0.9), sessions, early_us=early, late_us=late)
    assert best > bad.accuracy + 0.3
    result = run_cli(
        "tune", tmp_path / "recs", "--n", "3", "--w-e", "1", "--w-d", "1", "--trials", "5", "--json"
    )
    assert result.code == 0, result.err
    assert json_loads(result.out)["points"] == 6


def json_loads(text: str) -> dict[str, Any]:
    import json

    data = json.loads(text)
    assert isinstance(data, dict)
    return data


def test_button_sessions_are_scored_by_their_presses_and_replay_exactly(tmp_path: Path) -> None:
    config = load_config(overrides=["scenario.transition_s=0.7"])
    simulated = simulate_session(config, seed=5, condition=Mode.BUTTON)
    reasons = [e.reason.value for e in simulated.events if isinstance(e, PageAdvanced)]
    assert reasons == ["button"] * 7
    folder = write_recording(
        tmp_path, "b", config, simulated, participant="p", condition=Mode.BUTTON
    )
    (folder / "annotations.csv").unlink()  # the presses are the ground truth then
    recording = read_recording(folder)
    assert replay_recording(recording, recording.config()).events == simulated.events
    session = session_of(recording)
    assert sorted(session.truth_us) == list(range(1, 8))
    for params in grid((1, 3), (0.5, 1.0), (0.5, 1.5), (0.4,), (0.5,)):
        core = page_outcomes(
            replay_recording(recording, recording.config(as_overrides(params))).events
        )
        assert evaluate(session, labels(session, params.n), params) == core

"""The simulated participant who turns to someone else in the room, and a simulated
session that starts from the calibration check (docs/simulation.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gazed.config import Config, load_config
from gazed.core.metrics import page_outcomes
from gazed.core.pages import Reason
from gazed.core.timebase import to_us
from gazed.record.offline import OfflineSession, write_recording
from gazed.record.reader import read_recording
from gazed.record.schema import Kind
from gazed.study.participant import Participant, Profile, Scene
from gazed.study.population import KINDS, SOMEONE_ELSE_PAGES, draw_population
from gazed.study.replay import replay_recording
from gazed.study.simulate import simulate_session
from tests.study.test_population import _kind, _speech_session
from tests.support.cli import run_cli


def _targets(participant: Participant, page: int, seconds: float) -> list[tuple[float, float]]:
    participant.page_shown(page, 0)
    return [participant.target(to_us(t / 10)) for t in range(round(seconds * 10))]


def test_someone_else_is_looked_at_until_the_page_changes() -> None:
    config = load_config()
    scene = Scene.from_config(config)
    reader = Participant(Profile(elsewhere_share=1.0, glance_rate_hz=0.0), scene, seed=3)
    for page in range(1, 6):
        looks = _targets(reader, page, 30.0)
        first = next(i for i, p in enumerate(looks) if abs(p[0]) >= 0.35)
        someone = looks[first]
        assert 0.35 <= abs(someone[0]) <= 0.8
        assert abs(someone[1]) <= 0.1
        assert all(p == someone for p in looks[first:])  # held until the page changes
        reading_s = (reader.finished_us[page] - to_us(reader.profile.reaction_s)) / 1e6
        assert first / 10 <= reader.profile.reaction_s + 0.5 * reading_s + 0.1


def test_pages_not_given_up_are_read_exactly_as_without_the_trait() -> None:
    scene = Scene.from_config(load_config())
    plain = Participant(Profile(), scene, seed=8)
    sometimes = Participant(Profile(elsewhere_share=0.5), scene, seed=8)
    given_up = 0
    for page in range(1, 13):
        with_trait, without = _targets(sometimes, page, 15.0), _targets(plain, page, 15.0)
        if with_trait != without:
            given_up += 1
            continue
        assert sometimes.finished_us[page] == plain.finished_us[page]
    assert 2 <= given_up <= 10


def test_a_simulated_reader_who_turns_to_someone_lets_that_page_time_out() -> None:
    profile = Profile(elsewhere_share=1.0, glance_rate_hz=0.0, reading_s=4.0)
    session = simulate_session(_kind("paper"), profile=profile, seed=2, pages=4, speech_s=2.0)
    outcomes = page_outcomes(session.events)
    assert [o.reason for o in outcomes[:3]] == [Reason.TIMEOUT] * 3


def test_a_tenth_of_the_population_turns_to_someone_else() -> None:
    people = draw_population(600, seed=0)
    turning = [m for m in people if "turns to someone else" in m.traits]
    assert 0.06 < len(turning) / len(people) < 0.14
    low, high = SOMEONE_ELSE_PAGES
    assert all(low <= m.profile.elsewhere_share <= high for m in turning)
    assert all(m.profile.elsewhere_share == 0.0 for m in people if m not in turning)


# --- the calibration check ------------------------------------------------------------------


def _checked(kind: str, seed: int = 1) -> tuple[Config, OfflineSession]:
    profile = Profile(bias_pitch_deg=11.0, bias_yaw_deg=-4.0, speech_away=0.2)
    return _speech_session(kind, seed, profile=profile, pages=4, check=True)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", range(3))
def test_a_simulated_session_with_a_check_records_it_and_replays_exactly(
    tmp_path: Path, kind: str, seed: int
) -> None:
    config, session = _checked(kind, seed)
    folder = write_recording(tmp_path, "s", config, session, participant="p", pages=4)
    recording = read_recording(folder)
    anchors = [r for r in recording.records if r["type"] == Kind.ANCHORS]
    assert len(anchors) == 1
    collected = config.calibration.collect_s * 10
    assert 0.7 * collected <= len(anchors[0]["face"]) <= collected + 1
    assert 0.7 * collected <= len(anchors[0]["tablet"]) <= collected + 1
    assert replay_recording(recording, recording.config()).events == session.events
    check_s = 2 * (config.calibration.settle_s + config.calibration.collect_s)
    assert session.rows[0].t_us >= to_us(check_s)


def test_a_check_corrects_the_first_page_from_its_show() -> None:
    _, session = _checked("adaptive")
    # The same frames as the paper's session up to page 1's end; past the smoothing of
    # its first frames with the greeting's, each is moved by the check's correction.
    first_page = [s for s, page in session.samples if page == 1][3:8]
    _, without = _checked("paper")
    raw = {s.t_us: s.pitch_deg for s, page in without.samples if page == 1}
    shifted = [
        corrected - uncorrected
        for s in first_page
        if (corrected := s.pitch_deg) is not None and (uncorrected := raw[s.t_us]) is not None
    ]
    assert len(shifted) >= 3
    assert all(-12.0 < d < -5.0 for d in shifted)


def test_simulate_check_needs_a_recording_and_says_so_in_the_population_report(
    tmp_path: Path,
) -> None:
    refused = run_cli("simulate", "--out", "-", "--check")
    assert refused.code == 2
    assert "--check needs --recording" in refused.err
    written = run_cli("simulate", "--recording", tmp_path, "--pages", "2", "--check")
    assert written.code == 0, written.err
    [folder] = tmp_path.iterdir()
    assert any(r["type"] == Kind.ANCHORS for r in read_recording(folder).records)
    table = run_cli("simulate", "--population", "2", "--pages", "2", "--check")
    assert table.code == 0, table.err
    assert "a calibration check first" in table.out
    report = run_cli("simulate", "--population", "2", "--pages", "2", "--check", "--json")
    [figures] = report.json_lines()
    assert figures["check"] is True

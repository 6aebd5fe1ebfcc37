"""Robot speech in the simulation, the simulated population and ``gazed simulate --population``."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from gazed.config import Config, load_config
from gazed.core.aoi import Aoi
from gazed.core.metrics import page_outcomes
from gazed.core.pages import Mode, PageAdvanced, PageShown, Reason
from gazed.record.offline import OfflineSession, write_recording
from gazed.record.reader import read_recording
from gazed.record.schema import Kind
from gazed.study.participant import Listening, Participant, Profile, Scene
from gazed.study.population import (
    KINDS,
    Member,
    draw_population,
    kind_figures,
    population_report,
    run_member,
    without_bias,
)
from gazed.study.population_table import format_report
from gazed.study.replay import replay_recording
from gazed.study.simulate import Camera, simulate_session
from tests.support.cli import run_cli


def _kind(kind: str, *overrides: str) -> Config:
    return load_config(overrides=[f'detector.kind="{kind}"', *overrides])


def _aoi_of(scene: Scene, point: tuple[float, float]) -> Aoi:
    for aoi, rect in ((Aoi.FACE, scene.face), (Aoi.TABLET, scene.tablet)):
        if rect.x_min <= point[0] <= rect.x_max and rect.y_min <= point[1] <= rect.y_max:
            return aoi
    return Aoi.ELSEWHERE


# --- the participant ------------------------------------------------------------------------


def test_a_fixated_point_is_the_target_until_cleared() -> None:
    scene = Scene.from_config(load_config())
    p = Participant(Profile(noise_deg=0.0), scene, seed=3)
    p.page_shown(1, 0)
    reading = p.target(2_000_000)
    p.fixate((0.05, 0.3))
    assert {p.target(t) for t in (0, 2_000_000, 60_000_000)} == {(0.05, 0.3)}
    centre = Participant(Profile(noise_deg=0.0), scene, seed=3)
    centre.fixate((0.0, 0.0))
    # The origin lies 0.15 m below the eye at 1 m: straight ahead, atan(0.15) down.
    assert centre.gaze(0) == pytest.approx((0.0, -math.degrees(math.atan(0.15))))
    p.fixate(None)
    assert p.target(2_000_000) == reading


@pytest.mark.parametrize(
    ("shares", "listening", "aoi"),
    [
        ({}, Listening.FACE, Aoi.FACE),
        ({"speech_tablet": 1.0}, Listening.TABLET, Aoi.TABLET),
        ({"speech_away": 1.0}, Listening.AWAY, Aoi.ELSEWHERE),
    ],
)
def test_during_a_speech_the_participant_looks_where_the_profile_says(
    shares: dict[str, float], listening: Listening, aoi: Aoi
) -> None:
    scene = Scene.from_config(load_config())
    p = Participant(Profile(**shares), scene, seed=1)  # type: ignore[arg-type]
    assert p.robot_speaks(1_000_000, 3_000_000) is listening
    assert {_aoi_of(scene, p.target(t)) for t in range(1_000_000, 3_000_000, 100_000)} == {aoi}
    # Outside the speech, between pages, it looks at the face as ever.
    assert _aoi_of(scene, p.target(3_000_000)) is Aoi.FACE
    assert _aoi_of(scene, p.target(500_000)) is Aoi.FACE


def test_speech_contamination_is_drawn_per_speech_at_the_profile_share() -> None:
    scene = Scene.from_config(load_config())
    p = Participant(Profile(speech_tablet=0.3, speech_away=0.2), scene, seed=7)
    drawn = [p.robot_speaks(10_000_000 * k, 10_000_000 * k + 2_000_000) for k in range(400)]
    assert 0.2 < drawn.count(Listening.TABLET) / 400 < 0.4
    assert 0.12 < drawn.count(Listening.AWAY) / 400 < 0.28
    again = Participant(Profile(speech_tablet=0.3, speech_away=0.2), scene, seed=7)
    assert drawn == [again.robot_speaks(k, k + 1) for k in range(400)]


def test_a_reader_who_never_looks_back_by_share_times_out_everywhere() -> None:
    config = load_config()
    session = simulate_session(config, seed=2, profile=Profile(lookback_share=0.0))
    reasons = {e.reason for e in session.events if isinstance(e, PageAdvanced)}
    assert reasons == {Reason.TIMEOUT}


@pytest.mark.parametrize(
    ("knobs", "expected"),
    [
        ({"lookback_share": 1.5}, "lookback_share must be in"),
        ({"speech_tablet": -0.1}, "speech_tablet must be in"),
        ({"speech_away": float("nan")}, "speech_away must be in"),
        ({"speech_tablet": 0.7, "speech_away": 0.4}, "speech_tablet \\+ speech_away"),
    ],
)
def test_the_speech_and_lookback_share_knobs_are_bounded(
    knobs: dict[str, float], expected: str
) -> None:
    with pytest.raises(ValueError, match=expected):
        Profile(**knobs)  # type: ignore[arg-type]


# --- speech in the closed loop --------------------------------------------------------------


def test_without_speech_nothing_is_said() -> None:
    config = load_config()
    session = simulate_session(config, seed=4)
    assert session.says_us == []
    assert session == simulate_session(config, seed=4, speech_s=0.0)


def test_the_robot_speaks_before_every_page_and_the_page_follows_the_speech() -> None:
    session = simulate_session(
        _kind("adaptive"), seed=5, speech_s=1.5, camera=Camera(drop=0.3, jitter_ms=10)
    )
    shown = [e for e in session.events if isinstance(e, PageShown)]
    advanced = [e for e in session.events if isinstance(e, PageAdvanced)]
    assert len(session.says_us) == len(shown) == 7
    assert session.says_us[0][0] == session.rows[0].t_us
    for (start, end), page in zip(session.says_us, shown, strict=True):
        assert end - start == 1_500_000
        assert page.t_us == end
    assert [s for s, _ in session.says_us[1:]] == [a.t_us for a in advanced[:-1]]
    no_frames = [r.t_us for r in session.rows if r.t_us < session.says_us[0][1]]
    assert no_frames
    assert all(page is None for _, page in session.samples[: len(no_frames)])


def test_speech_is_bounded() -> None:
    with pytest.raises(ValueError, match="speech_s must be in"):
        simulate_session(load_config(), speech_s=float("nan"))


SPEECH_PROFILE = Profile(bias_pitch_deg=9.0, bias_yaw_deg=-3.0, speech_tablet=0.3, speech_away=0.2)


def _speech_session(
    kind: str,
    seed: int,
    condition: Mode = Mode.GAZE,
    *,
    profile: Profile = SPEECH_PROFILE,
    pages: int = 7,
    check: bool = False,
) -> tuple[Config, OfflineSession]:
    """A biased participant, speech before each page, a camera that jitters and drops."""
    config = _kind(kind)
    camera = Camera(jitter_ms=8, drop=0.1, face_loss=0.02)
    session = simulate_session(
        config,
        profile=profile,
        camera=camera,
        seed=seed,
        speech_s=2.0,
        condition=condition,
        pages=pages,
        check=check,
    )
    return config, session


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", range(4))
def test_a_simulated_recording_with_speech_replays_exactly(
    tmp_path: Path, kind: str, seed: int
) -> None:
    config, session = _speech_session(kind, seed)
    folder = write_recording(tmp_path, "s", config, session, participant="p")
    recording = read_recording(folder)
    assert recording.says_us() == session.says_us
    assert replay_recording(recording, recording.config()).events == session.events


@pytest.mark.parametrize("kind", KINDS)
def test_a_button_session_with_speech_replays_exactly(tmp_path: Path, kind: str) -> None:
    config, session = _speech_session(kind, 1, Mode.BUTTON)
    folder = write_recording(
        tmp_path,
        "s",
        config,
        session,
        participant="p",
        condition=Mode.BUTTON,
    )
    recording = read_recording(folder)
    assert replay_recording(recording, recording.config()).events == session.events


def test_a_say_is_recorded_after_its_frames_and_before_its_page(tmp_path: Path) -> None:
    config, session = _speech_session("adaptive", 2)
    folder = write_recording(tmp_path, "s", config, session, participant="p")
    records = read_recording(folder).records
    says = [(i, r) for i, r in enumerate(records) if r["type"] == Kind.SAY]
    pages = [i for i, r in enumerate(records) if r["type"] == Kind.PAGE]
    assert [r["page"] for _, r in says] == list(range(1, 8))
    for (i, say), page_index in zip(says, pages, strict=True):
        assert page_index == i + 1  # the page it precedes comes right after it
        assert records[page_index]["t_us"] == say["end_us"]
        frames_before = {r["t_us"] for r in records[:i] if r["type"] == Kind.FRAME}
        frames_after = {r["t_us"] for r in records[i:] if r["type"] == Kind.FRAME}
        assert all(t < say["end_us"] for t in frames_before)
        assert all(t >= say["end_us"] for t in frames_after)


# --- the population -------------------------------------------------------------------------


def test_a_population_is_deterministic_and_each_person_depends_on_their_index_alone() -> None:
    people = draw_population(30, seed=4)
    assert people == draw_population(30, seed=4)
    assert draw_population(10, seed=4) == people[:10]
    assert draw_population(10, seed=5) != people[:10]
    assert len({m.seed for m in people}) == 30


def test_the_population_spans_its_documented_ranges() -> None:
    people = draw_population(400, seed=0)
    glasses = [m for m in people if m.glasses]
    plain = [m for m in people if not m.glasses]
    assert 0.2 < len(glasses) / len(people) < 0.4
    assert max(abs(m.profile.bias_pitch_deg) for m in plain) <= 12.0
    assert max(abs(m.profile.bias_yaw_deg) for m in plain) <= 6.0
    assert max(abs(m.profile.bias_pitch_deg) for m in glasses) > 12.0
    assert min(m.profile.noise_deg for m in glasses) >= 7.5
    assert min(abs(m.profile.bias_pitch_deg) for m in people) < 0.5  # from none...
    assert max(abs(m.profile.bias_pitch_deg) for m in people) > 15.0  # ...to large
    assert any(m.profile.lookback_share == 0.0 for m in people)
    assert any(0.0 < m.profile.lookback_share < 1.0 for m in people)
    assert any(m.profile.speech_tablet >= 0.5 for m in people)
    assert len({m.camera.face_loss for m in people}) == 400


def test_the_unbiased_twin_differs_in_the_biases_alone() -> None:
    people = draw_population(20, seed=1)
    twins = without_bias(people)
    for person, twin in zip(people, twins, strict=True):
        assert twin.profile.bias_yaw_deg == twin.profile.bias_pitch_deg == 0.0
        biased = dataclasses.replace(
            twin.profile,
            bias_yaw_deg=person.profile.bias_yaw_deg,
            bias_pitch_deg=person.profile.bias_pitch_deg,
        )
        assert dataclasses.replace(twin, profile=biased) == person


def test_the_bias_scale_multiplies_the_biases_alone() -> None:
    people = draw_population(20, seed=6)
    assert draw_population(20, seed=6, bias_scale=0.0) == without_bias(people)
    doubled = draw_population(20, seed=6, bias_scale=2.0)
    for person, twice in zip(people, doubled, strict=True):
        assert twice.profile.bias_pitch_deg == pytest.approx(2 * person.profile.bias_pitch_deg)
        assert twice.profile.bias_yaw_deg == pytest.approx(2 * person.profile.bias_yaw_deg)
        assert without_bias([twice]) == without_bias([person])
    with pytest.raises(ValueError, match="bias_scale must be in"):
        draw_population(3, bias_scale=float("nan"))


def test_the_figures_of_one_session_follow_its_events() -> None:
    member = draw_population(1, seed=9)[0]
    config = _kind("paper")
    figures = run_member(config, member, pages=7, speech_s=2.0)
    session = simulate_session(
        config,
        profile=member.profile,
        camera=member.camera,
        seed=member.seed,
        speech_s=2.0,
    )
    outcomes = page_outcomes(session.events)
    assert figures.turns == 6
    assert figures.successful == sum(o.reason is Reason.GAZE for o in outcomes[:-1])
    assert len(figures.latencies_us) == figures.successful
    # Premature: a turn (an advance of a page before the last) more than 1 s before the
    # participant finished reading it, whatever advanced it.
    early = [
        e
        for e in session.events
        if isinstance(e, PageAdvanced)
        and e.page < 7
        and e.t_us < session.truth_us[e.page] - 1_000_000
    ]
    assert figures.premature == len(early)
    assert figures.premature_gaze == sum(e.reason is Reason.GAZE for e in early)
    pooled = kind_figures([figures, figures])
    assert pooled["turns"] == 12
    assert pooled["success"] == figures.successful / 6


def test_the_report_has_both_populations_and_kinds_and_consistent_targets() -> None:
    report = population_report(load_config(), 6, seed=2, pages=4, speech_s=1.5)
    assert report["participants"] == 6
    assert report["accept_s"] == [-1.0, 2.0]
    pops = report["populations"]
    assert set(pops) == {"biased", "unbiased"}
    keys = {
        "turns",
        "successful",
        "success",
        "success_median",
        "on_time",
        "timing_accuracy",
        "premature",
        "premature_rate",
        "premature_gaze",
        "premature_gaze_rate",
        "mean_latency_s",
    }
    for by_kind in pops.values():
        assert set(by_kind) == set(KINDS)
        for figures in by_kind.values():
            assert set(figures) == keys
            assert figures["turns"] == 6 * 3  # the same people, every page advances
            assert figures["success"] == figures["successful"] / figures["turns"]
            assert figures["on_time"] <= figures["successful"]
    targets = report["targets"]
    reference = pops["unbiased"]["paper"]["success"]
    assert targets["adaptive_recovers"] == pytest.approx(
        pops["biased"]["adaptive"]["success"] / reference
    )
    assert targets["bias_costs_paper"] == pytest.approx(
        1 - pops["biased"]["paper"]["success"] / reference
    )
    assert targets["unbiased_adaptive_minus_paper_points"] == pytest.approx(
        100 * (pops["unbiased"]["adaptive"]["success"] - reference)
    )
    assert set(report["adaptive_worse"]) == {"biased", "unbiased"}
    for group in report["groups"].values():
        assert 1 <= group["participants"] <= 6
    table = format_report(report)
    assert "success (turns by gaze)" in table
    assert "bias costs the paper" in table
    assert json.loads(json.dumps(report)) == report


def test_premature_counts_every_early_turn_and_which_were_by_gaze() -> None:
    # A slow reader who never looks back: every page times out at 10 s, long before the
    # 14 s or so the participant reads it; none of it is the detector's doing.
    slow = Member(
        0,
        3,
        Profile(
            reading_s=14.0, reading_sd_s=0.0, noise_deg=1.0, glance_rate_hz=0.0, lookback_share=0.0
        ),
        Camera(),
        False,
    )
    figures = run_member(_kind("paper"), slow, pages=4, speech_s=1.0)
    assert figures.turns == figures.premature == 3
    assert figures.premature_gaze == figures.successful == 0
    pooled = kind_figures([figures])
    assert pooled["premature_rate"] == 1.0
    assert pooled["premature_gaze_rate"] == 0.0


def test_both_kinds_see_the_same_people_reading_the_same_pages() -> None:
    member = draw_population(1, seed=3)[0]
    shown, frames = {}, {}
    for kind in KINDS:
        session = simulate_session(
            _kind(kind),
            profile=member.profile,
            camera=member.camera,
            seed=member.seed,
            speech_s=2.0,
        )
        show = {e.page: e.t_us for e in session.events if isinstance(e, PageShown)}
        # How long each page takes to read, from its show: the participant's, not the kind's.
        shown[kind] = {page: session.truth_us[page] - t for page, t in show.items()}
        frames[kind] = [r.t_us for r in session.rows]
    assert shown["paper"] == shown["adaptive"]
    common = min(len(f) for f in frames.values())
    assert common > 100
    assert frames["paper"][:common] == frames["adaptive"][:common]


def test_several_seeds_pool_their_draws_and_give_each_target_its_range() -> None:
    config = load_config()
    report = population_report(config, 3, seed=7, seeds=3, pages=3, speech_s=1.0)
    singles = [population_report(config, 3, seed=s, pages=3, speech_s=1.0) for s in (7, 8, 9)]
    assert report["seeds"] == 3
    assert [d["seed"] for d in report["draws"]] == [7, 8, 9]
    for draw, single in zip(report["draws"], singles, strict=True):
        for key in ("populations", "targets", "adaptive_worse", "groups"):
            assert draw[key] == single[key]
    for name in ("biased", "unbiased"):
        for kind in KINDS:
            pooled = report["populations"][name][kind]
            assert pooled["turns"] == 3 * 3 * 2
            assert pooled["successful"] == sum(
                s["populations"][name][kind]["successful"] for s in singles
            )
    for key, value in report["spread"].items():
        values = [s["targets"][key] for s in singles if s["targets"][key] is not None]
        assert value == ([min(values), max(values)] if values else None)
    assert "(draws " in format_report(report)
    assert "9 simulated participants (3 draws of 3, seeds 7 to 9)" in format_report(report)
    with pytest.raises(ValueError, match="seeds: 1 to"):
        population_report(config, 3, seeds=0)
    with pytest.raises(ValueError, match="at most 100000 participants"):
        population_report(config, 60_000, seeds=2)


def test_adaptive_beats_paper_on_a_strongly_biased_small_population() -> None:
    """Sanity, not a tuned figure: with every participant's pitch off by 14 degrees the
    paper's detector rarely sees a look back, and the offset learnt from the speeches and
    pages brings most of them back."""
    people = [
        dataclasses.replace(
            m,
            profile=dataclasses.replace(
                m.profile, bias_pitch_deg=14.0 * (-1) ** m.index, bias_yaw_deg=2.0
            ),
        )
        for m in draw_population(6, seed=11)
    ]
    figures = {
        kind: kind_figures([run_member(_kind(kind), m, pages=7, speech_s=2.0) for m in people])
        for kind in KINDS
    }
    assert figures["adaptive"]["successful"] > figures["paper"]["successful"]


def test_members_carry_their_traits() -> None:
    glasses = Member(0, 1, Profile(bias_pitch_deg=-11.0, lookback_share=0.5), Camera(), True)
    assert glasses.traits == ("glasses", "rare look-back", "bias >= 10 deg")
    assert Member(0, 1, Profile(speech_tablet=0.6), Camera(), False).traits == (
        "reads while the robot speaks",
    )


def test_a_population_has_at_least_one_participant() -> None:
    with pytest.raises(ValueError, match="a population has 1 to"):
        draw_population(0)


# --- the command line -----------------------------------------------------------------------


def test_simulate_population_json_is_the_report() -> None:
    result = run_cli("simulate", "--population", "3", "--seed", "5", "--pages", "3", "--json")
    assert result.code == 0, result.err
    [report] = result.json_lines()
    assert report == population_report(load_config(), 3, seed=5, pages=3)
    pooled = run_cli(
        "simulate", "--population", "2", "--seed", "5", "--seeds", "2", "--pages", "3", "--json"
    )
    assert pooled.code == 0, pooled.err
    [report] = pooled.json_lines()
    assert report == population_report(load_config(), 2, seed=5, seeds=2, pages=3)
    scaled = run_cli("simulate", "--population", "2", "--pages", "2", "--bias-scale", "2")
    assert scaled.code == 0, scaled.err
    assert "biases x 2" in scaled.out


def test_simulate_population_prints_a_table_and_takes_set() -> None:
    result = run_cli(
        "simulate",
        "--population",
        "2",
        "--pages",
        "2",
        "--speech-s",
        "1",
        "--set",
        "scenario.timeout_s=6",
    )
    assert result.code == 0, result.err
    assert "robot speech 1 s before each page" in result.out
    assert "biases x" not in result.out
    assert "without bias" in result.out
    assert "adaptive" in result.out


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--population", "2", "--out", "-"], "--out"),
        (["--population", "2", "--noise-deg", "3"], "--noise-deg"),
        (["--population", "2", "--condition", "button"], "--condition"),
        (["--json", "--out", "-"], "--json goes with --population"),
        (["--seeds", "2", "--out", "-"], "--seeds goes with --population"),
        (["--bias-scale", "0", "--out", "-"], "--bias-scale goes with --population"),
        (["--population", "2", "--bias-scale", "5"], "bias_scale must be in [0, 4]"),
        (["--population", "2", "--seeds", "0"], "must be from 1 to"),
        (["--out", "-", "--speech-s", "100"], "speech_s must be in"),
        (["--population", "0"], "must be from 1 to"),
    ],
)
def test_simulate_refuses_options_that_do_not_go_together(args: list[str], expected: str) -> None:
    result = run_cli("simulate", *args)
    assert result.code == 2
    assert expected in result.err
    assert "Traceback" not in result.err


def test_simulate_speech_s_writes_the_speeches_into_the_recording(tmp_path: Path) -> None:
    result = run_cli(
        "simulate",
        "--recording",
        tmp_path,
        "--pages",
        "3",
        "--speech-s",
        "1.5",
        "--speech-tablet",
        "0.5",
        "--set",
        'detector.kind="adaptive"',
    )
    assert result.code == 0, result.err
    recording = read_recording(tmp_path / "simulated-gaze-seed0")
    assert [e - s for s, e in recording.says_us()] == [1_500_000] * 3
    replayed = replay_recording(recording, recording.config())
    assert [e.page for e in replayed.events if isinstance(e, PageShown)] == [1, 2, 3]

"""The simulated participant and `gazed simulate`."""

from __future__ import annotations

import itertools
import shlex
from pathlib import Path

import pytest

from gazed.cli.replay import example_trace
from gazed.config import load_config
from gazed.config.builders import gaze_mapper
from gazed.core.aoi import Aoi
from gazed.core.metrics import success
from gazed.core.pages import Mode
from gazed.record.offline import write_recording
from gazed.record.reader import read_recording
from gazed.record.schema import Kind
from gazed.record.trace import Trace
from gazed.study.participant import Participant, Profile, Scene
from gazed.study.replay import replay_trace
from gazed.study.simulate import Camera, simulate_session
from tests.support.cli import run_cli
from tests.support.paths import REPO, modes, usual_umask
from tests.support.recordings import simulated_by_cli


def test_the_shipped_example_is_what_the_documented_command_makes(tmp_path: Path) -> None:
    readme = (REPO / "README.md").read_text()
    line = next(x.strip() for x in readme.splitlines() if x.strip().startswith("gazed simulate"))
    args = shlex.split(line)[1:]
    out_index = args.index("--out") + 1
    assert Path(args[out_index]) == example_trace().relative_to(REPO)
    args[out_index] = str(tmp_path / "again.csv")
    assert run_cli(*args).code == 0
    assert (tmp_path / "again.csv").read_bytes() == example_trace().read_bytes()


def test_deterministic_for_a_seed() -> None:
    config = load_config()
    camera = Camera(jitter_ms=5, drop=0.1, face_loss=0.05)
    a = simulate_session(config, camera=camera, seed=11)
    assert a == simulate_session(config, camera=camera, seed=11)
    assert a != simulate_session(config, camera=camera, seed=12)


def test_the_participant_answers_in_closed_loop_for_any_query_order() -> None:
    scene = Scene.from_config(load_config())
    p = Participant(Profile(), scene, seed=5)
    p.page_shown(1, 0)
    forward = [p.gaze(t) for t in range(0, 8_000_000, 100_000)]
    q = Participant(Profile(), scene, seed=5)
    q.page_shown(1, 0)
    backward = [q.gaze(t) for t in reversed(range(0, 8_000_000, 100_000))]
    assert forward == backward[::-1]


def _hit_rate(target: Aoi, noise_deg: float) -> float:
    config = load_config(overrides=["smoothing.window=1"])
    scene = Scene.from_config(config)
    participant = Participant(Profile(noise_deg=noise_deg), scene, seed=1)
    rect = scene.tablet if target is Aoi.TABLET else scene.face
    centre = rect.centre
    participant.target = lambda t_us: centre  # type: ignore[method-assign]
    mapper = gaze_mapper(config)
    n = 2000
    return (
        sum(mapper(t * 100_000, *participant.gaze(t * 100_000)).aoi is target for t in range(n)) / n
    )


def test_default_noise_lands_40_to_55_percent_of_samples_in_the_fixated_aoi() -> None:
    # The paper measured about 40 % (tablet) and 50 % (face) true positives.
    assert 0.38 <= _hit_rate(Aoi.TABLET, Profile().noise_deg) <= 0.5
    assert 0.45 <= _hit_rate(Aoi.FACE, Profile().noise_deg) <= 0.58
    assert _hit_rate(Aoi.TABLET, 1.0) > 0.95


def test_readers_who_look_back_advance_by_gaze_and_others_time_out() -> None:
    config = load_config()
    for seed in range(3):
        good = replay_trace(Trace("angles", simulate_session(config, seed=seed).rows), config)
        assert success(good.outcomes, 7).successful >= 5
        rows = simulate_session(config, seed=seed, profile=Profile(never_looks_back=True)).rows
        never = replay_trace(Trace("angles", rows), config)
        assert {o.reason.value for o in never.outcomes if o.reason} == {"timeout"}


@pytest.mark.parametrize("seed", range(12))
def test_a_replay_of_a_simulated_trace_makes_the_same_decisions(seed: int) -> None:
    """Closed loop and replay agree exactly, with jitter, drops (the first frame included)
    and a transition between pages."""
    config = load_config(overrides=["scenario.transition_s=0.8"])
    camera = Camera(jitter_ms=8, drop=0.1, face_loss=0.02)
    session = simulate_session(config, seed=seed, camera=camera)
    result = replay_trace(Trace("angles", session.rows), config)
    assert result.events == session.events
    assert [o.page for o in result.outcomes] == list(range(1, 8))
    assert all(o.advanced_us is not None for o in result.outcomes)
    for before, after in itertools.pairwise(result.outcomes):
        assert after.shown_us == before.advanced_us + 800_000  # type: ignore[operator]


def test_camera_knobs() -> None:
    config = load_config()
    rows = simulate_session(config, seed=1, pages=2, camera=Camera(rate_hz=20.0)).rows
    gaps = {b.t_us - a.t_us for a, b in itertools.pairwise(rows)}
    assert gaps == {50_000}
    rows = simulate_session(config, seed=1, camera=Camera(jitter_ms=30.0)).rows
    assert all(b.t_us >= a.t_us for a, b in itertools.pairwise(rows))
    assert len({r.t_us % 100_000 for r in rows}) > 10
    dropped = simulate_session(config, seed=1, pages=7, camera=Camera(drop=0.5)).rows
    holes = [b.t_us - a.t_us for a, b in itertools.pairwise(dropped)]
    assert max(holes) >= 300_000
    lost = simulate_session(config, seed=1, camera=Camera(face_loss=0.05, face_loss_s=0.5)).rows
    share = sum(r.yaw_deg is None for r in lost) / len(lost)
    assert 0.05 < share < 0.5


@pytest.mark.parametrize(
    ("knobs", "expected"),
    [
        ({"reading_s": 1e300}, "reading_s must be in"),
        ({"lookback_s": 1e-9}, "lookback_s must be in"),
        ({"glance_rate_hz": 1e7}, "glance_rate_hz must be in"),
        ({"bias_yaw_deg": float("nan")}, "bias_yaw_deg must be in"),
        ({"noise_deg": float("inf")}, "noise_deg must be in"),
    ],
)
def test_profile_knobs_are_bounded(knobs: dict[str, float], expected: str) -> None:
    with pytest.raises(ValueError, match=expected):
        Profile(**knobs)  # type: ignore[arg-type]


def test_camera_rate_is_bounded() -> None:
    with pytest.raises(ValueError, match="rate_hz must be in"):
        Camera(rate_hz=3e6)


def test_bias_moves_the_gaze() -> None:
    scene = Scene.from_config(load_config())
    a = Participant(Profile(), scene, seed=1)
    b = Participant(Profile(bias_yaw_deg=10.0, bias_pitch_deg=-5.0), scene, seed=1)
    ya, pa = a.gaze(123)
    yb, pb = b.gaze(123)
    assert yb - ya == pytest.approx(10.0)
    assert pb - pa == pytest.approx(-5.0)


@pytest.mark.parametrize("condition", list(Mode))
def test_a_simulated_recording_has_the_documented_fields_it_knows(
    tmp_path: Path, condition: Mode
) -> None:
    config = load_config()
    session = simulate_session(config, seed=2, pages=2, condition=condition)
    folder = write_recording(tmp_path, "s", config, session, participant="p", condition=condition)
    recording = read_recording(folder)
    assert recording.condition is condition
    sample = ["yaw", "pitch", "x", "y", "aoi"]
    frame = ["type", "n", "t_us", "yaw_raw", "pitch_raw", "eye", *sample, "page", "late"]
    assert {tuple(r) for r in recording.of(Kind.FRAME)} == {tuple(frame)}
    page = ["type", "n", "event", "page", "t_us", "transition_us", "deadline_us"]
    assert [list(r) for r in recording.of(Kind.PAGE)] == [page, page]
    deadlines = [r["deadline_us"] for r in recording.of(Kind.PAGE)]
    assert (deadlines == [None, None]) is (condition is Mode.BUTTON)
    assert [list(r) for r in recording.of(Kind.ADVANCE)] == [
        ["type", "n", "page", "t_us", "reason"]
    ] * 2
    assert recording.records[-1] == {
        "type": "end",
        "n": len(recording.records) - 1,
        "reason": "finished",
    }


def test_simulated_sessions_are_named_by_participant_condition_and_seed(tmp_path: Path) -> None:
    study = tmp_path / "study"
    sessions = [("p01", "gaze", 1), ("p02", "gaze", 1), ("p01", "button", 1), ("p01", "gaze", 2)]
    for participant, condition, seed in sessions:
        simulated_by_cli(study, participant, condition, seed, 2)
    assert sorted(p.name for p in study.iterdir()) == [
        "simulated-p01-button-seed1",
        "simulated-p01-gaze-seed1",
        "simulated-p01-gaze-seed2",
        "simulated-p02-gaze-seed1",
    ]
    recording = read_recording(study / "simulated-p02-gaze-seed1")
    assert (recording.participant, recording.condition) == ("p02", Mode.GAZE)
    again = run_cli("simulate", "--recording", study, "--participant", "p02", "--seed", "1")
    assert again.code == 2
    assert "simulated-p02-gaze-seed1 exists already" in again.err
    assert "--participant, --condition and --seed" in again.err


def test_a_participant_id_is_made_safe_for_the_sessions_name(tmp_path: Path) -> None:
    result = run_cli("simulate", "--recording", tmp_path, "--participant", "../p 3", "--pages", "1")
    assert result.code == 0, result.err
    (folder,) = tmp_path.iterdir()
    assert folder.name.startswith("simulated-_p_3-")
    assert folder.name.endswith("-gaze-seed0")
    assert read_recording(folder).participant == "../p 3"


def test_a_simulated_recordings_annotations_are_0600_whatever_the_umask(tmp_path: Path) -> None:
    with usual_umask():
        folder = simulated_by_cli(tmp_path / "study", "p01", "gaze", 1, 2)
    assert (folder / "annotations.csv").is_file()
    for path, mode in modes(tmp_path / "study").items():
        assert mode == (0o700 if path.is_dir() else 0o600), (path, oct(mode))

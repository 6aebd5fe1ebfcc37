"""Simulated recordings for the study tools, and parameter points as overrides."""

from __future__ import annotations

from pathlib import Path

from gazed.config import load_config
from gazed.record.offline import write_recording
from gazed.study.participant import Profile
from gazed.study.simulate import Camera, simulate_session
from gazed.study.tuning import Params
from tests.support.cli import run_cli

PROFILES = [
    (Profile(reading_s=4.0), Camera(jitter_ms=8, drop=0.05, face_loss=0.02)),
    (Profile(reading_s=6.0, noise_deg=12.0, glance_rate_hz=0.4), Camera(rate_hz=7.0)),
    (Profile(reading_s=3.0, never_looks_back=True), Camera(jitter_ms=20, drop=0.1)),
    (Profile(reading_s=5.0, bias_pitch_deg=6.0), Camera(rate_hz=12.0, face_loss=0.05)),
]
"""Participants unlike each other: readers fast and slow, noisy, biased, who never look back."""


def as_overrides(params: Params) -> list[str]:
    """The point as ``--set`` overrides, its adaptive keys included: written out here, not
    by the module under test (:meth:`Params.overrides`), so that the tests check it."""
    return [
        f"smoothing.window={params.n}",
        f"detector.w_e={params.w_e_s!r}",
        f"detector.w_d={params.w_d_s!r}",
        f"detector.tau_e={params.tau_e!r}",
        f"detector.tau_d={params.tau_d!r}",
        *(f"adaptive.{key}={value!r}" for key, value in params.adaptive),
    ]


def simulated_recordings(root: Path, *overrides: str, count: int = len(PROFILES)) -> list[Path]:
    """``count`` simulated sessions written under ``root``, one per profile in turn."""
    config = load_config(overrides=["scenario.transition_s=0.7", *overrides])
    folders = []
    for i in range(count):
        profile, camera = PROFILES[i % len(PROFILES)]
        simulated = simulate_session(config, profile=profile, camera=camera, seed=i)
        folders.append(write_recording(root, f"s{i:03d}", config, simulated, participant=f"p{i}"))
    return folders


def simulated_by_cli(
    study: Path, participant: str, condition: str, seed: int, pages: int, *knobs: str
) -> Path:
    """One session written by ``gazed simulate --recording`` into ``study`` (``knobs``: more
    of its options); its folder, named as the command names it."""
    result = run_cli(
        "simulate",
        "--recording",
        study,
        "--participant",
        participant,
        "--condition",
        condition,
        "--seed",
        str(seed),
        "--pages",
        str(pages),
        *knobs,
    )
    assert result.code == 0, result.err
    return study / f"simulated-{participant}-{condition}-seed{seed}"

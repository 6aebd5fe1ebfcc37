"""Differential tests: gazed's replay against an independent reference written from
algorithm.md alone (tests/oracle.py), on random traces neither was written for."""

from __future__ import annotations

import math
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from gazed.config import load_config
from gazed.record.trace import AngleRow, Trace, parse_trace
from gazed.study.replay import replay_trace
from gazed.study.simulate import Camera, simulate_session
from tests.support.oracle import reference_replay

LABELS = ["tablet", "face", "elsewhere", "none"]


@st.composite
def times(draw: st.DrawFn, size: int) -> list[float]:
    """Non-decreasing times on a 0.05 s grid with repeats, like a camera with jitter."""
    steps = draw(st.lists(st.sampled_from([0, 1, 1, 2, 2, 3, 8]), min_size=size, max_size=size))
    start = draw(st.integers(0, 20))
    out, k = [], start
    for step in steps:
        k += step
        out.append(round(k * 0.05, 3))
    return out


@st.composite
def params(draw: st.DrawFn) -> dict[str, Any]:
    return {
        "w_e": draw(st.sampled_from([0.1, 0.25, 0.5, 1.0])),
        "w_d": draw(st.sampled_from([0.1, 0.25, 0.5, 1.0])),
        "tau_e": draw(st.sampled_from([0.0, 0.25, 0.4, 0.5, 0.75, 1.0])),
        "tau_d": draw(st.sampled_from([0.0, 0.25, 0.5, 0.6, 1.0])),
        "min_samples": draw(st.integers(1, 4)),
        "count_missing": draw(st.booleans()),
        "timeout_s": draw(st.sampled_from([0.5, 1.0, 2.0, 10.0])),
        "transition_s": draw(st.sampled_from([0.0, 0.05, 0.3])),
        "pages": draw(st.integers(1, 4)),
        "window": draw(st.integers(1, 4)),
        "max_gap_s": draw(st.sampled_from([0.1, 0.5])),
    }


def _ours(trace: Trace, p: dict[str, Any], extra: list[str]) -> list[dict[str, Any]]:
    overrides = [
        f"detector.w_e={p['w_e']}",
        f"detector.w_d={p['w_d']}",
        f"detector.tau_e={p['tau_e']}",
        f"detector.tau_d={p['tau_d']}",
        f"detector.min_samples={p['min_samples']}",
        f"detector.count_missing={str(p['count_missing']).lower()}",
        f"scenario.timeout_s={p['timeout_s']}",
        f"smoothing.window={p['window']}",
        f"smoothing.max_gap_s={p['max_gap_s']}",
        *extra,
    ]
    result = replay_trace(
        trace,
        load_config(overrides=overrides),
        pages=p["pages"],
        transitions_us=round(p["transition_s"] * 1e6),
    )
    return result.timeline


def _same(ours: list[dict[str, Any]], theirs: list[dict[str, Any]]) -> None:
    assert len(ours) == len(theirs)
    for a, b in zip(ours, theirs, strict=True):
        assert list(a) == list(b), (a, b)
        for key in a:
            x, y = a[key], b[key]
            if isinstance(x, float) and isinstance(y, float):
                assert math.isclose(x, y, abs_tol=2e-6), (a, b)
            else:
                assert x == y, (a, b)


@settings(max_examples=300, deadline=None)
@given(data=st.data(), p=params())
def test_aoi_traces_agree_with_the_reference(data: st.DataObject, p: dict[str, Any]) -> None:
    n = data.draw(st.integers(1, 80))
    ts = data.draw(times(n))
    labels = data.draw(st.lists(st.sampled_from(LABELS), min_size=n, max_size=n))
    lines = ["t,aoi", *(f"{t},{a}" for t, a in zip(ts, labels, strict=True))]
    ours = _ours(parse_trace(lines, "hypothesis"), p, [])
    theirs = reference_replay(list(zip(ts, labels, strict=True)), **p)
    _same(ours, theirs)


AOIS = {"tablet": (-0.15, 0.15, 0.15, 0.40), "face": (-0.15, -0.15, 0.15, 0.12)}
GEOMETRY = [
    "geometry.eye_position_m=[0.0,-0.15,1.0]",
    "geometry.plane_rotation=[[1,0,0],[0,1,0],[0,0,1]]",
    "geometry.plane_origin_m=[0,0,0]",
    f"aoi.tablet={list(AOIS['tablet'])}",
    f"aoi.face={list(AOIS['face'])}",
]


@settings(max_examples=150, deadline=None)
@given(data=st.data(), p=params())
def test_angle_traces_agree_with_the_reference(data: st.DataObject, p: dict[str, Any]) -> None:
    n = data.draw(st.integers(1, 60))
    ts = data.draw(times(n))
    angle = st.floats(-40, 40, allow_nan=False).map(lambda v: round(v, 3))
    rows: list[tuple[float, float | None, float | None]] = []
    for t in ts:
        if data.draw(st.integers(0, 9)) == 0:
            rows.append((t, None, None))
        else:
            rows.append((t, data.draw(angle), data.draw(angle)))
    lines = ["t,yaw,pitch"] + [
        f"{t},{'' if y is None else y},{'' if q is None else q}" for t, y, q in rows
    ]
    ours = _ours(parse_trace(lines, "hypothesis"), p, GEOMETRY)
    theirs = reference_replay(
        rows,
        eye_position_m=(0.0, -0.15, 1.0),
        tablet=AOIS["tablet"],
        face=AOIS["face"],
        **p,
    )
    _same(ours, theirs)


def test_simulated_sessions_agree_with_the_reference() -> None:
    """Whole simulated sessions, noisy and lossy, with the defaults of the paper."""
    config = load_config(overrides=GEOMETRY)
    camera = Camera(jitter_ms=10, drop=0.05, face_loss=0.02)
    p: dict[str, Any] = {
        "w_e": 1.0, "w_d": 1.0, "tau_e": 0.4, "tau_d": 0.5, "min_samples": 2,
        "count_missing": False, "timeout_s": 10.0, "transition_s": 0.0, "pages": 7,
        "window": 3, "max_gap_s": 0.5,
    }  # fmt: skip
    for seed in range(4):
        rows: list[AngleRow] = simulate_session(config, camera=camera, seed=seed).rows
        ours = _ours(Trace("angles", rows), p, GEOMETRY)
        theirs = reference_replay(
            [(r.t_us / 1e6, r.yaw_deg, r.pitch_deg) for r in rows],
            eye_position_m=(0.0, -0.15, 1.0),
            tablet=AOIS["tablet"],
            face=AOIS["face"],
            **p,
        )
        _same(ours, theirs)

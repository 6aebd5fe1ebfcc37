"""Throughput of the pure core, in samples per second (the foundation's target: 50,000).

Measures, on one simulated trace of many pages, the per-frame core alone (signs,
smoothing, projection, AOI, detector, watchdog, page sequence) and the whole replay
(the same plus the JSON timeline). The core alone runs with both detector kinds side by
side, the robot speaking for the transition before every page; for ``adaptive`` it also
gives the cost per frame (its target: under 50 us) and of one offset estimate at a page
show. Medians of several runs; run it, don't assert on it:

    python scripts/bench_core.py [--pages 300] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from gazed.config import Config, load_config
from gazed.config.builders import calibrator, gaze_mapper, offline_scenario
from gazed.core.adaptive import Anchor, OffsetCalibrator
from gazed.core.pages import PageAdvanced
from gazed.record.trace import AngleRow, Trace
from gazed.study.replay import replay_trace
from gazed.study.simulate import Camera, simulate_session

TARGET = 50_000
ADAPTIVE_TARGET_US = 50.0
SPEECH_US = 2_000_000


def core_only(rows: list[AngleRow], pages: int, config: Config) -> None:
    """The per-frame core over ``rows``; the robot speaks for each page's transition."""
    offsets = calibrator(config)
    mapper = gaze_mapper(config, offsets)
    scenario = offline_scenario(
        config, pages, [SPEECH_US] * (pages - 1), rows[0].t_us, calibrator=offsets
    )

    def told(events: list[object]) -> None:
        for event in events:
            if offsets is not None and isinstance(event, PageAdvanced):
                offsets.say(event.t_us, event.t_us + SPEECH_US)

    for row in rows:
        told(scenario.catch_up(row.t_us))  # type: ignore[arg-type]
        aoi = mapper(row.t_us, row.yaw_deg, row.pitch_deg).aoi
        told(scenario.sample(row.t_us, aoi))  # type: ignore[arg-type]


def estimate_ms(rows: list[AngleRow], pages: int, config: Config, repeats: int) -> float:
    """The median time of one offset estimate, over every page show of a run."""
    times: list[float] = []
    original = OffsetCalibrator._estimate

    def timed(self: OffsetCalibrator, reading: list[Anchor] | None = None) -> None:
        start = time.perf_counter()
        original(self, reading)
        times.append(time.perf_counter() - start)

    OffsetCalibrator._estimate = timed  # type: ignore[method-assign]
    try:
        for _ in range(repeats):
            core_only(rows, pages, config)
    finally:
        OffsetCalibrator._estimate = original  # type: ignore[method-assign]
    return statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pages", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    config = load_config()
    camera = Camera(jitter_ms=5, drop=0.03, face_loss=0.01)
    rows = simulate_session(config, camera=camera, seed=1, pages=args.pages).rows
    trace = Trace("angles", rows)

    def rate(run: object) -> float:
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            run()  # type: ignore[operator]
            times.append(time.perf_counter() - start)
        return len(rows) / statistics.median(times)

    adaptive_config = load_config(overrides=['detector.kind="adaptive"'])
    core = rate(lambda: core_only(rows, args.pages, config))
    adaptive = rate(lambda: core_only(rows, args.pages, adaptive_config))
    replay = rate(lambda: replay_trace(trace, config, pages=args.pages))
    update_ms = estimate_ms(rows, args.pages, adaptive_config, 1)
    result = {
        "samples": len(rows),
        "core_samples_per_s": round(core),
        "adaptive_core_samples_per_s": round(adaptive),
        "adaptive_us_per_frame": round(1e6 / adaptive, 1),
        "paper_us_per_frame": round(1e6 / core, 1),
        "adaptive_estimate_ms": round(update_ms, 2),
        "replay_samples_per_s": round(replay),
        "target_samples_per_s": TARGET,
        "core_vs_target": round(core / TARGET, 2),
        "replay_vs_target": round(replay / TARGET, 2),
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"{len(rows)} samples, median of {args.repeats} runs")
    print(f"  core alone   {core:>10,.0f} samples/s  ({core / TARGET:.2f}x the 50,000 target)")
    print(f"  whole replay {replay:>10,.0f} samples/s  ({replay / TARGET:.2f}x)")
    print(
        f"  adaptive     {adaptive:>10,.0f} samples/s: {1e6 / adaptive:.1f} us per frame against "
        f"the paper's {1e6 / core:.1f} (target under {ADAPTIVE_TARGET_US:g} us); one offset "
        f"estimate at a page show {update_ms:.2f} ms"
    )


if __name__ == "__main__":
    main()

"""Throughput of the pure core, in samples per second (the foundation's target: 50,000).

Measures, on one simulated trace of many pages, the per-frame core alone (signs,
smoothing, projection, AOI, detector, watchdog, page sequence) and the whole replay
(the same plus the JSON timeline). Medians of several runs; run it, don't assert on it:

    python scripts/bench_core.py [--pages 300] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from gazed.config import load_config
from gazed.config.builders import gaze_mapper, offline_scenario
from gazed.record.trace import AngleRow, Trace
from gazed.study.replay import replay_trace
from gazed.study.simulate import Camera, simulate_session

TARGET = 50_000


def core_only(rows: list[AngleRow], pages: int) -> None:
    config = load_config()
    mapper = gaze_mapper(config)
    scenario = offline_scenario(config, pages, [0] * (pages - 1), rows[0].t_us)
    for row in rows:
        scenario.catch_up(row.t_us)
        scenario.sample(row.t_us, mapper(row.t_us, row.yaw_deg, row.pitch_deg).aoi)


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

    core = rate(lambda: core_only(rows, args.pages))
    replay = rate(lambda: replay_trace(trace, config, pages=args.pages))
    result = {
        "samples": len(rows),
        "core_samples_per_s": round(core),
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


if __name__ == "__main__":
    main()

"""Benchmark ``pbvs-companion replay``: input records (IMU, baro, GNSS, attitude, detections) per second.

Usage: python tools/bench_replay.py [RECORDING] [--runs 5]
Without a recording it first records a 10 s ``paper-sim`` flight. Prints the median and p99 of
the replay rate over the runs, the recording's flight time against the replay's wall time, and
the machine. A benchmark, not a test: these machines are noisy, so the figure is read by a
person, never asserted.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from pbvs_companion.replay import replay_file


def _record(path: Path) -> None:
    from pbvs_companion.sim.runner import SimOptions, run_simulation
    from pbvs_companion.sim.scenario import load_scenario, with_overrides

    scenario = with_overrides(load_scenario("paper-sim"), duration_s=10.0, seed=1)
    run_simulation(SimOptions(scenario=scenario, work_dir=path.parent, record=path))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("recording", nargs="?", type=Path)
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    path = args.recording
    if path is None:
        path = Path(tempfile.mkdtemp(prefix="pbvs-bench-replay-")) / "paper-sim.pbvsrec"
        print(f"recording a 10 s paper-sim flight to {path}")
        _record(path)
    replay_file(path)  # imports and caches warm
    rates, walls = [], []
    flight_s = 0.0
    inputs = 0
    for _ in range(args.runs):
        t0 = time.perf_counter()
        result = replay_file(path)
        wall = time.perf_counter() - t0
        walls.append(wall)
        rates.append(result.samples / wall)
        flight_s = result.report["duration_s"]
        inputs = result.samples
    rate = np.asarray(rates)
    wall = np.asarray(walls)
    print(
        f"replay of {path.name}: {inputs} inputs, {flight_s:.1f} s of flight, {args.runs} runs\n"
        f"  rate  median {np.median(rate):.0f} inputs/s, p99 (slowest) {np.percentile(rate, 1):.0f} inputs/s\n"
        f"  wall  median {np.median(wall):.2f} s, p99 {np.percentile(wall, 99):.2f} s "
        f"({flight_s / np.median(wall):.1f}x faster than the flight)\n"
        f"  machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )


if __name__ == "__main__":
    main()

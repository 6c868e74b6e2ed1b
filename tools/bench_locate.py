"""Benchmark one ``locate`` solve (wgs84, off-axis pixel, lever arm, with covariance).

Usage: python tools/bench_locate.py [--n 20000]
Prints the median and p99 in microseconds and the machine it ran on. A benchmark, not a test:
these machines are noisy, so the figure is read by a person, never asserted.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from pbvs_companion.model.camera import Intrinsics
from pbvs_companion.model.locate import Sigmas, locate
from pbvs_companion.model.rotation import body_to_ned


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=20000)
    args = parser.parse_args()
    intrinsics = Intrinsics(2058.9, 2058.9, 959.5, 539.5, distortion=(-0.1, 0.02, 0.0, 0.0, 0.0))
    sigmas = Sigmas(tilt_rad=math.radians(0.3), azimuth_rad=math.radians(0.7), height_m=0.1, pixel_px=0.5)
    R_nb = body_to_ned(0.02, -0.03, 1.0)
    rng = np.random.default_rng(1)
    tilts = rng.uniform(0.2, 1.3, args.n)
    azimuths = rng.uniform(-math.pi, math.pi, args.n)
    samples_ns = np.empty(args.n)
    for i in range(args.n):
        t0 = time.perf_counter_ns()
        locate(
            26.054807,
            119.198058,
            10.0,
            5.0,
            float(tilts[i]),
            float(azimuths[i]),
            pixel_px=(990.0, 560.0),
            intrinsics=intrinsics,
            lever_arm_body_m=(0.1, 0.0, 0.05),
            R_nb=R_nb,
            sigmas=sigmas,
        )
        samples_ns[i] = time.perf_counter_ns() - t0
    us = samples_ns / 1000.0
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print(
        f"locate (wgs84, pixel, lever arm, covariance): n={args.n} median {np.median(us):.1f} us, p99 {np.percentile(us, 99):.1f} us"
    )


if __name__ == "__main__":
    main()

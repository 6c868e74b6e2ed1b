#!/usr/bin/env python3
"""Vision speed benchmark: the renderer and every detector through the tracker, one thread.

Prints the median and p99 of each timing and the machine it ran on. ``--frames`` sets the
frames per scene (default 600); ``--json`` prints the bench document of ``pbvs-companion bench``
plus the renderer's timings.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import cv2
import numpy as np

from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.sim.render import render_frame
from pbvs_companion.sim.vision_bench import ARUCO_SCENE, cpu_model, run_bench
from pbvs_companion.vision.camera import PinholeCamera


def bench_render(n: int = 60) -> dict[str, float]:
    cam = PinholeCamera(1920, 1080, 2058.9, 2058.9, 959.5, 539.5)
    rng = np.random.default_rng(0)
    out = {}
    for label, blur, noise in (("plain", (0.0, 0.0), 0.0), ("blur_noise", (6.0, 2.0), 3.0)):
        times = []
        for k in range(n + 3):
            R = camera_to_ned(0.1, math.radians(10 + 50 * k / n), 0.02 * k)
            pos = -12.0 * R[:, 2]
            t0 = time.perf_counter_ns()
            render_frame(ARUCO_SCENE, cam, R, pos, rng, blur_motion_px=blur, noise_sigma=noise)
            if k >= 3:  # the first calls build the cached textures
                times.append((time.perf_counter_ns() - t0) / 1e6)
        out[f"render_{label}_p50_ms"] = round(float(np.percentile(times, 50)), 2)
        out[f"render_{label}_p99_ms"] = round(float(np.percentile(times, 99)), 2)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    render = bench_render()
    result = run_bench(args.frames)
    result["render_1920x1080"] = render
    result["machine"]["load_avg_1m"] = round(os.getloadavg()[0], 2)
    if args.json:
        print(json.dumps(result, indent=1))
        return
    print(
        f"machine: {cpu_model()}, {os.cpu_count()} cores, load {result['machine']['load_avg_1m']}, opencv {cv2.__version__}, 1 thread"
    )
    for k, v in render.items():
        print(f"  {k}: {v}")
    for name, row in result["detectors"].items():
        print(
            f"  {name:<11} track p50 {row['track_p50_ms']} ms  p99 {row['track_p99_ms']} ms  acquire p50 {row['acquire_p50_ms']} ms"
            f"  p99 {row['acquire_p99_ms']} ms  fps {row['fps']}  detect {row['detect_rate']}  false {row['false_detection_rate']}"
            f"  centre err p50 {row['center_err_px_p50']} px  p99 {row['center_err_px_p99']} px"
        )


if __name__ == "__main__":
    main()

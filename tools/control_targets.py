"""Measure the servo targets of issue 5 on the shared gimbal plant (tau 40 ms, 180 deg/s).

Usage: python tools/control_targets.py [--seeds N]
"""

from __future__ import annotations

import argparse
import platform

import numpy as np

from pbvs_companion.sim.servo_runs import flyby, step_response


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    print(f"machine: {platform.machine()} python {platform.python_version()}; 30 fps, 60 ms latency, 100 Hz control")
    settle = []
    over = []
    for axis in (0, 1):
        for step in (100.0, -100.0):
            for seed in range(args.seeds):
                _, m = step_response(step_px=step, axis=axis, seed=seed)
                settle.append(m.settle_s)
                over.append(m.overshoot_fraction)
    print(
        f"step 100 px (both axes, both signs, {len(settle)} runs): settle to 5 px max {max(settle):.3f} s "
        f"median {float(np.median(settle)):.3f} s; overshoot max {100 * max(over):.1f}%"
    )
    for feed in (True, False):
        errs = []
        for seed in range(args.seeds):
            run = flyby(speed_m_s=2.0, closest_m=10.0, height_m=3.5, feed_motion=feed, seed=seed)
            errs.append(float(np.hypot(run.error_px[:, 0], run.error_px[:, 1]).max()))
        print(f"fly-by 2 m/s at 10 m (3.5 m up), motion compensation {feed}: max error {max(errs):.1f} px")


if __name__ == "__main__":
    main()

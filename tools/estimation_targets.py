"""Measure the estimation targets of issue 5: AHRS vs paper mode, filter NEES, height outage.

Usage: python tools/estimation_targets.py [--seeds N] [--runs N]
"""

from __future__ import annotations

import argparse
import math
import platform

import numpy as np

from pbvs_companion.config.estimation import AttitudeConfig
from pbvs_companion.estimation.attitude import AhrsEstimator, PaperEstimator
from pbvs_companion.estimation.testing import (
    attitude_errors,
    attitude_scenario,
    height_outage_scenario,
    position_filter_monte_carlo,
    soft_iron_calibration,
)


def _run(est, sim, t_end: float, t_eval: float):
    out = []
    for i in range(round(t_end * sim.config.rate_hz)):
        t = i / sim.config.rate_hz
        s = sim.sample(t)
        if est.update(s) is not None and t >= t_eval:
            out.append((t, est.history.rotation_at(s.t_ns)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--runs", type=int, default=200)
    args = parser.parse_args()
    print(f"machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()}")
    for profile in ("stop_and_go", "sinusoid"):
        for seed in range(args.seeds):
            sim, truth, t_end = attitude_scenario(seed=seed, accel_profile=profile)
            hard, soft = soft_iron_calibration(sim)
            field = sim.config.mag_field_ned_ut
            decl = math.atan2(field[1], field[0])
            cfg = AttitudeConfig(mag_hard_iron_ut=hard, mag_soft_iron=soft)
            ahrs = attitude_errors(_run(AhrsEstimator(cfg, decl), sim, t_end, 10.0), truth)
            paper = attitude_errors(_run(PaperEstimator(cfg, decl), sim, t_end, 10.0), truth)
            print(
                f"attitude {profile:11s} seed {seed}: ahrs tilt RMS {math.degrees(ahrs.tilt_rms_rad):.3f} deg"
                f" (max {math.degrees(ahrs.tilt_max_rad):.2f}), azimuth RMS {math.degrees(ahrs.azimuth_rms_rad):.3f} deg"
                f" (max {math.degrees(ahrs.azimuth_max_rad):.2f}); paper tilt RMS {math.degrees(paper.tilt_rms_rad):.2f} deg,"
                f" azimuth RMS {math.degrees(paper.azimuth_rms_rad):.2f} deg"
            )
    mc = position_filter_monte_carlo(runs=args.runs, steps=100, outlier_rate=0.05, seed=0)
    print(
        f"filter MC {args.runs} runs x 100 fixes: mean NEES {mc.mean_nees[10:].mean():.3f} "
        f"(95% bounds {mc.nees_bounds[0]:.3f}..{mc.nees_bounds[1]:.3f}, {100 * mc.fraction_in_bounds:.1f}% of steps inside), "
        f"mean NIS {mc.mean_nis:.3f}, outliers rejected {mc.outliers_rejected}/{mc.outliers}, "
        f"good rejected {mc.good_rejected}/{mc.good}, mean error N/E {mc.mean_error_ne_m[0]:+.4f}/{mc.mean_error_ne_m[1]:+.4f} m "
        f"(+-{mc.mean_error_sigma_m[0]:.4f})"
    )
    for pnp in (True, False):
        for seed in range(3):
            _, err = height_outage_scenario(pnp=pnp, seed=seed)
            print(
                f"height 10-min outage pnp={pnp} seed {seed}: RMS {math.sqrt(float(np.mean(err**2))):.3f} m, "
                f"max {float(np.max(np.abs(err))):.3f} m, last-minute mean {float(np.mean(err[-1500:])):+.3f} m"
            )


if __name__ == "__main__":
    main()

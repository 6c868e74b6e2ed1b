"""Measure the estimation targets of issue 5: AHRS vs paper mode, filter NEES, height outage.

Usage: python tools/estimation_targets.py [--seeds N] [--runs N] [--height-only] [--height-seeds N]
"""

from __future__ import annotations

import argparse
import math
import platform

import numpy as np

from pbvs_companion.config.estimation import AttitudeConfig, HeightConfig
from pbvs_companion.estimation.ahrs import AhrsEstimator
from pbvs_companion.estimation.attitude import PaperEstimator
from pbvs_companion.sim.fixtures import (
    attitude_errors,
    attitude_scenario,
    height_outage_run,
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
    parser.add_argument("--height-only", action="store_true", help="only the height outage cases")
    parser.add_argument("--height-seeds", type=int, default=5)
    args = parser.parse_args()
    print(f"machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()}")
    if not args.height_only:
        _attitude_and_filter(args)
    _height(args.height_seeds)


def _attitude_and_filter(args: argparse.Namespace) -> None:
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


# (label, keyword arguments of height_outage_run); the first is the target case.
HEIGHT_CASES: tuple[tuple[str, dict[str, object]], ...] = (
    ("paper-field baro 0.15 m @ 50 Hz, PnP 10 Hz, linear drift", {}),
    ("paper-field baro 0.15 m @ 50 Hz, PnP 10 Hz, random-walk drift", {"drift": "random_walk"}),
    ("harsh baro 0.3 m @ 25 Hz, PnP 10 Hz, linear drift", {"baro_noise_m": 0.3, "baro_rate_hz": 25.0}),
    (
        "harsh baro 0.3 m @ 25 Hz, PnP 10 Hz, random-walk drift",
        {"baro_noise_m": 0.3, "baro_rate_hz": 25.0, "drift": "random_walk"},
    ),
    ("paper-field baro, PnP 2 Hz, linear drift", {"pnp_rate_hz": 2.0}),
    (
        "harsh baro, PnP 2 Hz, linear drift (the previous scenario + IMU)",
        {"baro_noise_m": 0.3, "baro_rate_hz": 25.0, "pnp_rate_hz": 2.0},
    ),
    (
        "harsh baro 0.3 m @ 25 Hz, PnP 10 Hz, default config (baro_noise_m 0.15)",
        {"baro_noise_m": 0.3, "baro_rate_hz": 25.0, "config": HeightConfig()},
    ),
    ("paper-field baro, PnP 10 Hz with a 0.5% scale error (focal length)", {"pnp_scale_error": 0.005}),
    ("paper-field baro, no accelerometer (fallback model)", {"accel": False}),
    (
        "harsh baro, PnP 2 Hz, no accelerometer (the previous scenario)",
        {"accel": False, "baro_noise_m": 0.3, "baro_rate_hz": 25.0, "pnp_rate_hz": 2.0},
    ),
    ("paper-field baro, no PnP (drift unbounded)", {"pnp": False}),
)


def _height(seeds: int) -> None:
    for label, kwargs in HEIGHT_CASES:
        maxima = []
        for seed in range(seeds):
            run = height_outage_run(seed=seed, **kwargs)  # type: ignore[arg-type]
            maxima.append(run.max_m)
            print(
                f"height 10-min outage [{label}] seed {seed}: max {run.max_m:.3f} m, RMS {run.rms_m:.3f} m, "
                f"mean NEES {run.mean_nees:.2f}, |e| <= 2 sigma {100 * run.within_2_sigma:.1f}%, "
                f"mean sigma {float(np.mean(run.sigma_m)):.3f} m"
            )
        print(f"height [{label}]: worst max over {seeds} seeds {max(maxima):.3f} m (target <= 0.15 m)")


if __name__ == "__main__":
    main()

"""Measure the servo targets: the servo law alone on the shared plant (issue 5), and with
``--daemon`` the built-in ``servo-step`` scenario through the whole daemon (issue 22).

Usage: python tools/control_targets.py [--seeds N] [--daemon [--first-seed S] [--gimbal B]]

``--daemon`` runs one simulation at a time (seeds S..S+N-1) with the gimbal backend ``B`` (stm32,
siyi or mavlink: the emulated gimbal speaks its protocol) and prints each seed's settle time and
overshoot, the worst of them, and exits 1 if any seed measured no step or missed the target.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys

import numpy as np

from pbvs_companion.config.control import ServoConfig
from pbvs_companion.sim.servo_runs import flyby, kicked_hover, step_response

# Issue 22's servo-step row: settle within the tolerance and overshoot, worst seed.
DAEMON_SETTLE_TARGET_S = 0.35
DAEMON_OVERSHOOT_TARGET = 0.10


def servo_law(seeds: int) -> None:
    print(f"machine: {platform.machine()} python {platform.python_version()}; 30 fps, 60 ms latency, 100 Hz control")
    settle = []
    over = []
    for axis in (0, 1):
        for step in (100.0, -100.0):
            for seed in range(seeds):
                _, m = step_response(step_px=step, axis=axis, seed=seed)
                settle.append(m.settle_s)
                over.append(m.overshoot_fraction)
    print(
        f"step 100 px (both axes, both signs, {len(settle)} runs): settle to 5 px max {max(settle):.3f} s "
        f"median {float(np.median(settle)):.3f} s; overshoot max {100 * max(over):.1f}%"
    )
    for feed in (True, False):
        errs = []
        for seed in range(seeds):
            run = flyby(speed_m_s=2.0, closest_m=10.0, height_m=3.5, feed_motion=feed, seed=seed)
            errs.append(float(np.hypot(run.error_px[:, 0], run.error_px[:, 1]).max()))
        print(f"fly-by 2 m/s at 10 m (3.5 m up), motion compensation {feed}: max error {max(errs):.1f} px")
    # The daemon's joint samples are 10-40 ms old when its servo runs: moved on to the command's instant or not.
    for delay_s in (0.015, 0.035):
        for extrapolation_s in (0.1, 0.0):
            cfg = ServoConfig(max_joint_extrapolation_s=extrapolation_s)
            knocks = [kicked_hover(joint_delay_s=delay_s, config=cfg, seed=seed)[1] for seed in range(seeds)]
            flybys = [flyby(joint_delay_s=delay_s, config=cfg, seed=seed) for seed in range(seeds)]
            worst_flyby = max(float(np.hypot(r.error_px[:, 0], r.error_px[:, 1]).max()) for r in flybys)
            print(
                f"joints {1000 * delay_s:.0f} ms late, extrapolated up to {extrapolation_s} s: knocked hover settle max "
                f"{max(m.settle_s for m in knocks):.3f} s, overshoot max {100 * max(m.overshoot_fraction for m in knocks):.1f}%; "
                f"fly-by max error {worst_flyby:.1f} px"
            )
    knock_phases()


def knock_phases() -> None:
    """A knock falling at phases a third of a frame period apart, 50 Hz 0.1-deg samples 30 ms late, the
    joints at exposure from the samples as the daemon takes them: unsure detections passed over or all taken."""
    coarse = {"joint_delay_s": 0.03, "joint_rate_hz": 50.0, "joint_resolution_rad": math.radians(0.1)}
    for hold_s in (ServoConfig().anchor_hold_max_s, 0.0):
        cfg = ServoConfig(anchor_hold_max_s=hold_s)
        runs = [
            kicked_hover(kick_at_s=1.0 + k * 0.0099, exposure_joints_from_samples=True, config=cfg, **coarse)[1]
            for k in range(4)
        ]
        print(
            f"knock phases 0-30 ms after a frame, anchor_hold_max_s {hold_s}: overshoot "
            f"{', '.join(f'{100 * m.overshoot_fraction:.1f}' for m in runs)} %, settle max {max(m.settle_s for m in runs):.3f} s"
        )


def through_the_daemon(first_seed: int, seeds: int, gimbal: str = "stm32") -> int:
    from pbvs_companion.sim.runner import SimOptions, run_simulation
    from pbvs_companion.sim.scenario import load_scenario, with_overrides

    print(
        f"servo-step through the daemon, gimbal {gimbal}; machine: {platform.machine()}, {os.cpu_count()} cores, "
        f"load {os.getloadavg()}"
    )
    settles: list[float] = []
    overshoots: list[float] = []
    failed = False
    for seed in range(first_seed, first_seed + seeds):
        scenario = with_overrides(load_scenario("servo-step"), seed=seed, gimbal=gimbal)
        result = run_simulation(SimOptions(scenario=scenario))
        servo, report = result.report["servo"], result.report
        sim = report["simulator"]
        context = (
            f"lock {report['lock_fraction']:.3f}, latency p50 {report['latency_ms']['p50'] or float('nan'):.0f} ms, "
            f"exposures lost {sim['exposures_lost']}, wall {result.wall_s:.0f} s"
        )
        if not servo["measured"]:
            print(f"seed {seed}: no step measured: {servo['reason']} ({context})")
            failed = True
            continue
        settle = servo["settle_s"]
        settles.append(np.inf if settle is None else settle)
        overshoots.append(servo["overshoot"])
        settle_text = "never" if settle is None else f"{settle:.3f} s"
        print(
            f"seed {seed}: settle {settle_text}, overshoot {100 * servo['overshoot']:.1f}% "
            f"(seen {servo['seen_px']:.0f} of {servo['step_px']:.0f} px, hover within {servo['hover_px']:.1f} px; {context})"
        )
    if settles:
        worst_settle, worst_over = max(settles), max(overshoots)
        print(
            f"worst: settle {worst_settle:.3f} s (target <= {DAEMON_SETTLE_TARGET_S} s), overshoot "
            f"{100 * worst_over:.1f}% (target <= {100 * DAEMON_OVERSHOOT_TARGET:.0f}%)"
        )
        failed |= worst_settle > DAEMON_SETTLE_TARGET_S or worst_over > DAEMON_OVERSHOOT_TARGET
    return 1 if failed else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--daemon", action="store_true", help="servo-step through the whole daemon (simulator)")
    parser.add_argument("--first-seed", type=int, default=1)
    parser.add_argument("--gimbal", choices=("stm32", "siyi", "mavlink"), default="stm32", help="with --daemon")
    args = parser.parse_args()
    if args.daemon:
        return through_the_daemon(args.first_seed, args.seeds, args.gimbal)
    servo_law(args.seeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Freeze the gimbal stream for N s mid-track and score every fix the FC receives afterwards.

    .venv/bin/python tools/gimbal_freeze.py --freeze 1 5 10 --mode stop [--seed 3]

Runs the simulator (fast_scenario of the fault tests: 1 m ArUco, hover 10 m away) through the
real daemon; once tracking, the emulator's stream freezes (sim/gimbal_emulator.py ``freeze``). For
each fix-3 GPS_INPUT at the test peer (scored against the truth at its GPS time) it prints, per second after the stream returned, the worst
horizontal error over the claimed ``horiz_accuracy`` (1 sigma), and counts GPS_INPUTs sent while
the gimbal was silent. A simulator figure: the scenario's world, not a flight.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "integration" / "faults"))

from faults_support import Watcher, fast_scenario, gps_input_errors_m

from pbvs_companion import clock
from pbvs_companion.sim.runner import SimOptions, run_simulation

AFTER_S = 25.0


def freeze_run(freeze_s: float, mode: str, seed: int, work_dir: Path, after_s: float = AFTER_S) -> dict:
    """One run; returns the freeze window and (t_s, err_m, sigma_m) of each fix-3 GPS_INPUT."""
    events: dict = {}

    async def started(*, daemon, emulator, peer, camera, t0_ns, world):
        del camera
        w = Watcher(daemon, t0_ns, work_dir / "status.json")
        w.start()
        try:
            await w.wait_for_tracking(fixes=15)
            await asyncio.sleep(2.0)
            events["freeze"] = w.now_s()
            emulator.freeze(freeze_s, mode)
            await w.sleep_until(events["freeze"] + freeze_s)
            events["resume"] = w.now_s()
            await w.sleep_until(events["resume"] + after_s)
            events.update(peer=peer, world=world, t0_ns=t0_ns, status=daemon.status())
            events["wall_minus_monotonic_ns"] = clock.wall_ns() - clock.monotonic_ns()
        finally:
            await w.stop()
        return True

    scenario = fast_scenario(world_s=60.0, seed=seed, jitter=False)
    run_simulation(SimOptions(scenario=scenario, work_dir=work_dir, hooks={"started": started}))
    # Scored at the instant each GPS_INPUT is valid for (its GPS time), not at its arrival.
    events["fixes"] = gps_input_errors_m(
        events["peer"], events["world"], events["t0_ns"], events["wall_minus_monotonic_ns"]
    )
    return events


def summarise(freeze_s: float, mode: str, events: dict) -> float:
    """Print the per-second table; return the worst error/sigma after the stream returned."""
    f0, r0 = events["freeze"], events["resume"]
    fixes = events["fixes"]
    stale = [f for f in fixes if f0 + 0.35 < f[0] < r0]  # max_fix_age_ms 250 + transport slack
    after = [f for f in fixes if f[0] >= r0]
    worst = max((err / sigma for _, err, sigma in after), default=math.nan)
    first = after[0][0] - r0 if after else math.nan
    print(f"freeze {freeze_s:g} s ({mode}): {len(stale)} GPS_INPUT sent while frozen; first fix {first:.1f} s after")
    print(f"  resume; worst err/sigma after resume {worst:.2f}")
    for k in range(int(AFTER_S)):
        sec = [f for f in after if r0 + k <= f[0] < r0 + k + 1]
        if sec:
            e, s = max(sec, key=lambda f: f[1] / f[2])[1:]
            print(f"  +{k:2d} s: n={len(sec):2d} worst err {e:5.2f} m sigma {s:5.2f} m ratio {e / s:5.2f}")
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--freeze", type=float, nargs="+", default=[1.0, 5.0, 10.0])
    parser.add_argument("--mode", default="stop", choices=["stop", "stall", "mute"])
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()
    for freeze_s in args.freeze:
        with tempfile.TemporaryDirectory() as tmp:
            summarise(freeze_s, args.mode, freeze_run(freeze_s, args.mode, args.seed, Path(tmp)))


if __name__ == "__main__":
    main()

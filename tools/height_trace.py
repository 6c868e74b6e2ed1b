"""Time series of a simulated run's height filter: its error against the truth, beside what drove it.

Usage: python tools/height_trace.py [--scenario NAME] [--seed N] [--duration S] [--bin-s S] [--json FILE]

It runs ``pbvs-companion sim``'s simulation (the real daemon) with the height filter's inputs
wrapped, and prints, per ``--bin-s`` of simulated time: the height's mean error (m) and its mean
1-sigma, the true horizontal speed and the speed the filter was given, the barometer's true error
(drift + wash + warm-up) and its field part (wash + warm-up), the filter's baro bias and wash
states with their 1-sigma, the ranges fused / offered and their mean height error along the ray
(``range * cos``), and the true height. Then the height's error at the ranges and at the baro
samples (mean, RMS, p99 of the magnitude, NEES). ``--json``: every logged sample.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pbvs_companion.model.atmosphere import pressure_altitude_m  # noqa: E402


class _HeightHooks:
    """The simulator's ``started`` hook: wrap the daemon's height filter inputs and log each."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []

    async def started(self, *, daemon: Any, emulator: Any, peer: Any, camera: Any, t0_ns: int, world: Any) -> bool:
        del emulator, peer, camera
        self.height, self.world, self.t0_ns = daemon.height, world, t0_ns
        height = daemon.height
        baro, pnp = height.update_baro, height.update_pnp_range

        def update_baro(sample: Any, speed: float | None = 0.0) -> None:
            innovation = None
            if height.t_ns is not None and speed is not None:
                x = height.kf.x[:, 0]
                z = pressure_altitude_m(sample.pressure_pa) - height.landmark_alt_m
                innovation = z - float(x[0] + x[2] + x[5] * speed)
            baro(sample, speed)
            self._log("baro", sample.t_ns, speed_given_m_s=speed, innovation_m=innovation)

        def update_pnp_range(t_ns: int, range_m: float, sigma_range_m: float, cos: float, **kw: Any) -> bool:
            fused = pnp(t_ns, range_m, sigma_range_m, cos, **kw)
            self._log("range", t_ns, fused=fused, range_height_m=range_m * cos, sigma_range_m=sigma_range_m)
            return fused

        height.update_baro, height.update_pnp_range = update_baro, update_pnp_range
        return False

    def _log(self, kind: str, t_ns: int, **extra: Any) -> None:
        height, world = self.height, self.world
        if height.t_ns is None:
            return
        t_s = (t_ns - self.t0_ns) / 1e9
        v = world.vehicle.state(t_s, geodetic=False)
        true_h = -(float(v.position_ned_m[2]) + float((v.R_nb @ np.asarray(world.lever_arm_b))[2]))
        self.rows.append(
            {
                "kind": kind,
                "t_s": t_s,
                "true_h_m": true_h,
                "speed_m_s": math.hypot(float(v.velocity_ned_m_s[0]), float(v.velocity_ned_m_s[1])),
                "x": height.kf.x[:, 0].tolist(),
                "sigma": np.sqrt(np.maximum(np.diag(height.kf.P), 0.0)).tolist(),
                "baro_error_m": world.baro_height_m(t_s),
                "baro_field_error_m": world.baro_field_error_m(t_s),
                **extra,
            }
        )


def _bin_line(t_s: float, rows: list[dict[str, Any]]) -> str:
    err = [r["x"][0] - r["true_h_m"] for r in rows]
    ranges = [r for r in rows if r["kind"] == "range"]
    given = [r["speed_given_m_s"] for r in rows if r["kind"] == "baro" and r["speed_given_m_s"] is not None]
    last = rows[-1]
    range_err = np.mean([r["range_height_m"] - r["true_h_m"] for r in ranges]) if ranges else math.nan
    return (
        f"{t_s:5.0f} {np.mean(err):+7.3f} {np.mean([r['sigma'][0] for r in rows]):6.3f}"
        f" {np.mean([r['speed_m_s'] for r in rows]):5.2f} {np.mean(given) if given else math.nan:5.2f}"
        f" {np.mean([r['baro_error_m'] for r in rows]):+6.3f} {np.mean([r['baro_field_error_m'] for r in rows]):+6.3f}"
        f" {last['x'][2]:+6.3f}±{last['sigma'][2]:.3f} {last['x'][5]:+6.3f}±{last['sigma'][5]:.3f}"
        f" {sum(r['fused'] for r in ranges):3d}/{len(ranges):<3d} {range_err:+6.3f} {last['true_h_m']:5.1f}"
    )


def summarise(rows: list[dict[str, Any]], bin_s: float, skip_s: float = 5.0) -> str:
    lines = ["  t_s  err_m  sig_m speed given baro_e field  bias±1s       wash±1s    rng   rng_e   h_m"]
    end_s = max((r["t_s"] for r in rows), default=0.0)
    for k in range(math.ceil(end_s / bin_s) + 1):
        chunk = [r for r in rows if k * bin_s <= r["t_s"] < (k + 1) * bin_s]
        if chunk:
            lines.append(_bin_line(k * bin_s, chunk))
    for kind in ("range", "baro"):
        sel = [r for r in rows if r["kind"] == kind and r["t_s"] > skip_s]
        if not sel:
            continue
        e = np.array([r["x"][0] - r["true_h_m"] for r in sel])
        s = np.array([r["sigma"][0] for r in sel])
        lines.append(
            f"height error at the {kind} updates after {skip_s:g} s: n {len(e)}, mean {e.mean():+.3f},"
            f" rms {math.sqrt(float(np.mean(e**2))):.3f}, p99 {np.percentile(np.abs(e), 99):.3f} m,"
            f" rms 1-sigma {math.sqrt(float(np.mean(s**2))):.3f} m, NEES {float(np.mean((e / s) ** 2)):.2f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from pbvs_companion.sim.runner import SimOptions, run_simulation
    from pbvs_companion.sim.scenario import load_scenario, with_overrides

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="field-realistic")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--duration", type=float)
    parser.add_argument("--bin-s", type=float, default=2.0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    scenario = with_overrides(load_scenario(args.scenario), duration_s=args.duration, seed=args.seed)
    hooks = _HeightHooks()
    result = run_simulation(SimOptions(scenario=scenario, hooks={"started": hooks.started}))
    print(f"height trace: {scenario.name}, seed {scenario.seed}, {scenario.duration_s:g} s")
    print(summarise(hooks.rows, args.bin_s))
    radius = result.report.get("error_radius_m") or {}
    print(f"report: error radius mean {radius.get('mean', math.nan):.3f} m, RMSE {radius.get('rmse', math.nan):.3f} m")
    if args.json is not None:
        args.json.write_text(json.dumps({"rows": hooks.rows, "report": result.report}) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())

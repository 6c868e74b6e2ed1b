"""Offline AHRS accuracy in the simulator's world: EmulatorCore + _World, no asyncio, no pty.

The gimbal emulator is stepped sample by sample with the scenario's vehicle truth, stabilisation
jitter and IMU vibration; its wire output is decoded and fed to the AHRS at the exact sample time.
The gimbal is pointed at landmark 0 by joint-angle commands at the camera frame rate (what the
daemon's servo achieves: the landmark on the optical axis, the jitter left in). The error is
against the true camera attitude at each IMU sample, after a warm-up.

    python tools/ahrs_closed_loop.py --scenario paper-field --seeds 1-5
    python tools/ahrs_closed_loop.py --scenario gnss-dropout --seeds 1-5 --external-accel
    python tools/ahrs_closed_loop.py --set acceleration_rejection_deg=5 --set gain=0.5
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pbvs_companion.clock import NS_PER_S
from pbvs_companion.config.estimation import AttitudeConfig
from pbvs_companion.estimation.ahrs import AhrsEstimator
from pbvs_companion.estimation.kinematic import VelocityDifferentiator
from pbvs_companion.gimbal.protocol import Decoder, Encoder, WireImu
from pbvs_companion.messages import AngleCommand, ImuSample
from pbvs_companion.model.declination import declination_rad
from pbvs_companion.model.rotation import camera_angles, wrap_pi
from pbvs_companion.sim.gimbal_sensors import camera_kinematics
from pbvs_companion.sim.runner import _World, emulator_core
from pbvs_companion.sim.scenario import Scenario, load_scenario, with_overrides

_COMMAND_HZ = 30.0
_FC_VELOCITY_HZ = 10.0  # fc.streams.global_position_int_hz
_FC_UPDATE_HZ = 50.0  # the simulator's FC updates its state this often (sim.runner._PEER_UPDATE_HZ)


@dataclass(frozen=True, slots=True)
class AxisStats:
    rms_deg: float
    max_deg: float
    nees_rms: float  # RMS of error / reported sigma (1.0 is honest)


@dataclass(frozen=True, slots=True)
class RunResult:
    scenario: str
    seed: int
    samples: int
    tilt: AxisStats
    azimuth: AxisStats
    roll: AxisStats
    # The azimuth while the in-flight hard-iron fit was in use, and from when (None: never).
    azimuth_fitted: AxisStats | None = None
    fitted_from_s: float | None = None


ExternalAccel = Callable[[float, np.ndarray, np.random.Generator], np.ndarray]


def _stats(err_rad: np.ndarray, sigma_rad: np.ndarray) -> AxisStats:
    return AxisStats(
        rms_deg=math.degrees(float(np.sqrt(np.mean(err_rad**2)))),
        max_deg=math.degrees(float(np.max(np.abs(err_rad)))),
        nees_rms=float(np.sqrt(np.mean((err_rad / sigma_rad) ** 2))),
    )


def _pointing_joints(world: _World, t_s: float) -> AngleCommand:
    """Joint angles that put landmark 0 (the origin) on the optical axis, roll 0."""
    v = world.vehicle.state(t_s, geodetic=False)
    camera_n = np.asarray(v.position_ned_m) + v.R_nb @ world.lever_arm_b
    d_b = v.R_nb.T @ (-camera_n)
    yaw = math.atan2(d_b[1], d_b[0])
    pitch = math.atan2(-d_b[2], math.hypot(d_b[0], d_b[1]))  # pitch up +
    return AngleCommand(yaw_rad=yaw, pitch_rad=pitch, roll_rad=0.0)


class _FcVelocityFeed:
    """What the daemon does with the FC's GLOBAL_POSITION_INT, at ``rate_hz``: the simulator's FC
    velocity (the truth at its last 50 Hz update plus the scenario's wandering EKF error) in whole
    cm/s, differentiated by the pipeline's :class:`VelocityDifferentiator`."""

    def __init__(self, scenario: Scenario, world: _World, rate_hz: float, start_ns: int) -> None:
        self.world = world
        self.period_ns = round(NS_PER_S / rate_hz)
        self.next_ns = start_ns
        self.rng = np.random.default_rng(scenario.seed + 2000)
        self.sigma_m_s = scenario.gnss.ekf_velocity_sigma_m_s
        self.keep = math.exp(-1.0 / rate_hz / scenario.gnss.ekf_velocity_tau_s)
        self.error_m_s = np.zeros(3)
        self.differentiator = VelocityDifferentiator()
        self.sent: list[tuple[int, np.ndarray]] = []  # (t_ns, NED m/s) as the daemon got them, the newest few

    def step(self, t_ns: int, t_s: float, est: AhrsEstimator) -> None:
        """Hand the AHRS the acceleration once a velocity is due (estimated for its span's middle)."""
        if t_ns < self.next_ns:
            return
        # As the simulator's FC: the EKF velocity is the truth at its last 50 Hz update plus a
        # slowly wandering error, stamped on arrival.
        t_value_s = math.floor(t_s * _FC_UPDATE_HZ) / _FC_UPDATE_HZ
        v_true = np.asarray(self.world.vehicle.state(t_value_s, geodetic=False).velocity_ned_m_s, dtype=float)
        keep = self.keep
        self.error_m_s = keep * self.error_m_s + self.sigma_m_s * math.sqrt(
            1.0 - keep * keep
        ) * self.rng.standard_normal(3)
        sent = np.round((v_true + self.error_m_s) * 100.0) / 100.0
        self.sent = [*self.sent[-9:], (t_ns, sent)]
        estimate = self.differentiator.update(t_ns, sent)
        if estimate is not None:
            est.set_external_acceleration(*estimate)
            if self.differentiator.last_span is not None:
                est.set_external_acceleration_span(*self.differentiator.last_span)
        self.next_ns += self.period_ns


class _AttitudeErrors:
    """The AHRS's error against the true camera attitude, sample by sample."""

    def __init__(self) -> None:
        self.errors: list[tuple[float, float, float]] = []
        self.sigmas: list[tuple[float, float, float]] = []
        self.fitted: list[bool] = []
        self.fitted_from_s: float | None = None

    def add(self, t_s: float, att: Any, R_true: np.ndarray, est: AhrsEstimator) -> None:
        roll, tilt, az = camera_angles(R_true)
        self.errors.append((att.tilt_rad - tilt, wrap_pi(att.azimuth_rad - az), wrap_pi(att.roll_rad - roll)))
        self.sigmas.append((att.sigma_tilt_rad, att.sigma_azimuth_rad, att.sigma_roll_rad))
        ready = est.hard_iron is not None and est.hard_iron.ready
        self.fitted.append(ready)
        if ready and self.fitted_from_s is None:
            self.fitted_from_s = t_s

    def result(self, scenario: Scenario) -> RunResult:
        e = np.asarray(self.errors)
        s = np.asarray(self.sigmas)
        f = np.asarray(self.fitted, dtype=bool)
        return RunResult(
            scenario.name,
            scenario.seed,
            len(e),
            _stats(e[:, 0], s[:, 0]),
            _stats(e[:, 1], s[:, 1]),
            _stats(e[:, 2], s[:, 2]),
            _stats(e[f, 1], s[f, 1]) if f.any() else None,
            self.fitted_from_s,
        )


def run(
    scenario: Scenario,
    config: AttitudeConfig,
    *,
    warmup_s: float = 10.0,
    duration_s: float | None = None,
    external_accel: ExternalAccel | None = None,
    external_accel_hz: float = 50.0,
    fc_velocity_hz: float | None = None,
) -> RunResult:
    """One scenario/seed: the AHRS against the true camera attitude after ``warmup_s``.

    ``external_accel(t_s, truth_accel_ned, rng)`` supplies the vehicle acceleration the daemon
    would pass to ``set_external_acceleration`` (None: not supplied), at ``external_accel_hz``.
    ``fc_velocity_hz`` instead does what the daemon does with the FC's GLOBAL_POSITION_INT
    (:class:`_FcVelocityFeed`).
    """
    world = _World(scenario)
    start_ns = 1_000 * NS_PER_S
    core = emulator_core(scenario, world, start_ns)
    origin = world.origin
    est = AhrsEstimator(config, declination_rad(origin.lat_deg, origin.lon_deg, scenario.site.date, origin.alt_m))
    decoder, encoder = Decoder(), Encoder()
    rng = np.random.default_rng(scenario.seed + 1000)
    end_s = duration_s if duration_s is not None else scenario.duration_s
    cmd_period_ns = round(NS_PER_S / _COMMAND_HZ)
    ext_period_ns = round(NS_PER_S / external_accel_hz)
    next_cmd_ns = next_ext_ns = start_ns
    velocity = _FcVelocityFeed(scenario, world, fc_velocity_hz, start_ns) if fc_velocity_hz else None
    errors = _AttitudeErrors()
    while True:
        t_ns = core.next_due_ns()
        t_s = (t_ns - start_ns) / NS_PER_S
        if t_s > end_s:
            break
        if t_ns >= next_cmd_ns:
            core.receive(encoder.encode(_pointing_joints(world, t_s)), t_ns)
            next_cmd_ns += cmd_period_ns
        if external_accel is not None and t_ns >= next_ext_ns:
            a_true = np.asarray(world.vehicle.state(t_s, geodetic=False).accel_ned_m_s2, dtype=float)
            est.set_external_acceleration(t_ns, external_accel(t_s, a_true, rng))
            next_ext_ns += ext_period_ns
        if velocity is not None:
            velocity.step(t_ns, t_s, est)
        core.advance(t_ns)
        for event in decoder.feed(core.take_output()):
            if not isinstance(event, WireImu):
                continue
            att = est.update(ImuSample(t_ns, event.accel_m_s2, event.gyro_rad_s, event.mag_ut, event.temperature_c))
            if att is None or t_s < warmup_s:
                continue
            angles, rates = core.joints_rad(t_s)
            R_true, _ = camera_kinematics(world.body_state(t_s), angles, rates)
            errors.add(t_s, att, R_true, est)
    return errors.result(scenario)


def truth_accel(t_s: float, a_true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The vehicle's true kinematic acceleration (best case)."""
    return a_true


def noisy_accel(sigma_m_s2: float) -> ExternalAccel:
    """The truth plus white noise of ``sigma_m_s2`` per axis (an FC EKF / position filter)."""

    def supply(t_s: float, a_true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return a_true + sigma_m_s2 * rng.standard_normal(3)

    return supply


def _parse_seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-", 1)
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


def _parse_set(items: Sequence[str]) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = value.lower() == "true" if value.lower() in ("true", "false") else float(value)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", action="append", help="built-in name or file (repeatable); default both")
    p.add_argument("--seeds", default="1-5")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    p.add_argument("--warmup", type=float, default=10.0)
    p.add_argument("--set", action="append", default=[], help="AttitudeConfig override KEY=VALUE")
    p.add_argument(
        "--external-accel",
        choices=("none", "truth", "noisy", "fc"),
        default="none",
        help="fc: the FC's 10 Hz velocity (whole cm/s), differentiated as the daemon does",
    )
    p.add_argument("--external-accel-sigma", type=float, default=0.3, help="m/s^2 per axis for 'noisy'")
    args = p.parse_args(argv)
    config = AttitudeConfig(**_parse_set(args.set))
    supply = {"none": None, "fc": None, "truth": truth_accel, "noisy": noisy_accel(args.external_accel_sigma)}[
        args.external_accel
    ]
    fc_velocity_hz = _FC_VELOCITY_HZ if args.external_accel == "fc" else None
    names = args.scenario or ["paper-field", "gnss-dropout"]
    print(f"config overrides: {_parse_set(args.set) or 'none'}; external accel: {args.external_accel}")
    print(
        f"{'scenario':14s} seed | tilt rms/max  nis | az rms/max  nis | roll rms/max  nis | az fitted rms nis from"
        "   (deg; nis = rms err/sigma; s)"
    )
    for name in names:
        rows = []
        for seed in _parse_seeds(args.seeds):
            scenario = with_overrides(load_scenario(name), seed=seed)
            r = run(
                scenario,
                config,
                warmup_s=args.warmup,
                duration_s=args.duration,
                external_accel=supply,
                fc_velocity_hz=fc_velocity_hz,
            )
            rows.append(r)
            print(
                f"{r.scenario:14s} {r.seed:4d} | {r.tilt.rms_deg:5.2f} {r.tilt.max_deg:5.2f} {r.tilt.nees_rms:4.2f} |"
                f" {r.azimuth.rms_deg:5.2f} {r.azimuth.max_deg:5.2f} {r.azimuth.nees_rms:4.2f} |"
                f" {r.roll.rms_deg:5.2f} {r.roll.max_deg:5.2f} {r.roll.nees_rms:4.2f} |"
                + (
                    f" {r.azimuth_fitted.rms_deg:5.2f} {r.azimuth_fitted.nees_rms:4.2f} {r.fitted_from_s:5.1f}"
                    if r.azimuth_fitted is not None and r.fitted_from_s is not None
                    else "   never fitted"
                )
            )
        worst = {k: max(getattr(r, k).rms_deg for r in rows) for k in ("tilt", "azimuth", "roll")}
        print(
            f"{name:14s} worst RMS: tilt {worst['tilt']:.2f}, azimuth {worst['azimuth']:.2f}, roll {worst['roll']:.2f}"
        )
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

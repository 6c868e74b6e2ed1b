#!/usr/bin/env python3
"""Micro-benchmark of the daemon's per-IMU-sample path and its servo tick, on one core, no I/O.

    .venv/bin/python tools/bench_imu_path.py              # µs per call, median and p99 of the repeats
    .venv/bin/python tools/bench_imu_path.py --profile    # and cProfile's top functions of each

The per-sample path is what the event loop runs for one STM32 IMU frame: the decoder's ``feed``
of its bytes, the link's host-time mapping, and the estimation chain's ``on_imu`` (the ``ahrs``
attitude of the shipped config/pbvs.toml, its history, the height's vertical specific force),
on a synthetic 200 Hz stream of a camera that turns and jitters at 15 deg of tilt, with the FC's
velocity at 10 Hz. The servo tick is :meth:`VisualServo.command` with a detection and motion.
A benchmark, never a test: quote the load average it prints (docs/performance.md).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import math
import os
import pstats
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pbvs_companion.config import load_config
from pbvs_companion.control.servo import Motion, VisualServo
from pbvs_companion.daemon.startup import intrinsics_from_config, site_declination_rad
from pbvs_companion.estimation.chain import EstimationPipeline
from pbvs_companion.gimbal.link import GimbalLink
from pbvs_companion.gimbal.protocol import Encoder, WireImu
from pbvs_companion.messages import ImuSample, JointAngles, VehicleVelocity
from pbvs_companion.model.rotation import camera_to_ned

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 200.0
FIELD_NED_UT = np.array([35.0, -2.0, 30.0])


def imu_stream(seconds: float, seed: int = 1) -> list[ImuSample]:
    """A camera at 15 deg of tilt turning 10 deg/s in azimuth with a degree of jitter, at 200 Hz."""
    rng = np.random.default_rng(seed)
    out = []
    dt = 1.0 / RATE_HZ
    for k in range(round(seconds * RATE_HZ)):
        t = k * dt
        jitter = math.radians(1.0) * math.sin(2 * math.pi * 3.0 * t)
        R_nc = camera_to_ned(jitter, math.radians(15.0) + jitter, math.radians(10.0) * t)
        R_next = camera_to_ned(
            math.radians(1.0) * math.sin(2 * math.pi * 3.0 * (t + dt)),
            math.radians(15.0) + math.radians(1.0) * math.sin(2 * math.pi * 3.0 * (t + dt)),
            math.radians(10.0) * (t + dt),
        )
        dR = R_nc.T @ R_next
        gyro = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / (2 * dt)
        accel = R_nc.T @ np.array([0.0, 0.0, -9.80665]) + rng.normal(0, 0.05, 3)
        mag = R_nc.T @ FIELD_NED_UT + rng.normal(0, 0.2, 3)
        out.append(
            ImuSample(
                round(t * 1e9) + 1_000_000_000,
                tuple(float(v) for v in accel),
                tuple(float(v) for v in gyro + rng.normal(0, 0.002, 3)),
                tuple(float(v) for v in mag),
                30.0,
            )
        )
    return out


def pipeline() -> EstimationPipeline:
    config = load_config(ROOT / "config" / "pbvs.toml")
    return EstimationPipeline(config, intrinsics_from_config(config), site_declination_rad(config))


def feed_chain(chain: EstimationPipeline, samples: list[ImuSample]) -> Callable[[ImuSample], None]:
    """``chain.on_imu`` with the FC's velocity (zero, at 10 Hz) interleaved as the daemon gets it."""
    every = round(RATE_HZ / 10.0)
    counter = [0]

    def step(sample: ImuSample) -> None:
        counter[0] += 1
        if counter[0] % every == 0:
            chain.on_vehicle_velocity(VehicleVelocity(sample.t_ns, (0.0, 0.0, 0.0)))
        chain.on_imu(sample)

    return step


def _timed(fn: Callable[[], None], repeats: int) -> list[float]:
    """Wall µs of each call; the last entry is the thread CPU µs per call over them all (a shared
    host preempts the wall figures, not the CPU one)."""
    times = []
    cpu0 = time.thread_time_ns()
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        times.append((time.perf_counter_ns() - t0) / 1e3)
    times.append((time.thread_time_ns() - cpu0) / 1e3 / repeats)
    return times


def bench_on_imu(seconds: float, profile: bool) -> tuple[list[float], str]:
    warmup, profiled = round(10.0 * RATE_HZ), round(5.0 * RATE_HZ) if profile else 0
    samples = imu_stream(seconds + 15.0)
    chain = pipeline()
    step = feed_chain(chain, samples)
    for s in samples[:warmup]:  # past the AHRS's start-up and the hard iron's first fit
        step(s)
    rest = iter(samples[warmup:])
    times = _timed(lambda: step(next(rest)), round(seconds * RATE_HZ))
    return times, _profile(lambda: [step(next(rest)) for _ in range(profiled)]) if profile else ""


def bench_link(n: int, profile: bool) -> tuple[list[float], str]:
    config = load_config(ROOT / "config" / "pbvs.toml")
    link = GimbalLink.__new__(GimbalLink)  # the receive path alone: no loop, no port
    GimbalLink.__init__(link, config.gimbal.stm32, on_message=lambda msg: None)
    encoder = Encoder()
    frames = [
        encoder.encode(WireImu(k * 5000, (0.1, 0.2, -9.8), (0.01, 0.02, 0.03), (30.0, 1.0, 20.0), 30.0))
        for k in range(n)
    ]
    clock_ns = [0]

    def fake_clock() -> int:
        clock_ns[0] += 5_000_000
        return clock_ns[0]

    link._clock_ns = fake_clock
    it = iter(frames)
    times = _timed(lambda: link._on_data(next(it)), n)
    return times, ""


def bench_servo(n: int, profile: bool) -> tuple[list[float], str]:
    config = load_config(ROOT / "config" / "pbvs.toml")
    servo = VisualServo(config.servo, intrinsics_from_config(config))
    joints = JointAngles(0, 0.1, -0.3, 0.01)
    servo.on_detection(0, (1000.0, 500.0), joints)
    motion = Motion((0.5, -0.2, 0.1), 10.0, camera_to_ned(0.01, 0.02, 0.3))
    t = [0]

    def tick() -> None:
        t[0] += 11_000_000
        if t[0] > 200_000_000:
            t[0] = 11_000_000
            servo._last_t_ns = None
        servo.note_sent(t[0], None)
        servo.command(t[0], JointAngles(t[0] - 5_000_000, 0.1, -0.3, 0.01), motion)

    for _ in range(100):
        tick()
    return _timed(tick, n), _profile(lambda: [tick() for _ in range(2000)]) if profile else ""


def _profile(fn: Callable[[], object]) -> str:
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(18)
    return out.getvalue()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="of the IMU stream timed (default 20)")
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    print(f"# load average {os.getloadavg()}")
    for name, (times, prof) in (
        ("link receive (decode + host time), per IMU frame", bench_link(4000, args.profile)),
        ("EstimationPipeline.on_imu (ahrs, history, height)", bench_on_imu(args.seconds, args.profile)),
        ("VisualServo.command (a servo tick)", bench_servo(4000, args.profile)),
    ):
        a = np.asarray(times[:-1])
        print(
            f"{name}: wall median {np.median(a):.1f} µs, p99 {np.percentile(a, 99):.1f} µs;"
            f" CPU mean {times[-1]:.1f} µs; n {a.size}"
        )
        if prof:
            print(prof)
    print(f"# load average {os.getloadavg()}")


if __name__ == "__main__":
    main()

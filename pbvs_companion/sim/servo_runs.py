"""The visual servo in closed loop with the shared gimbal plant, for tests and tools/control_targets.py.

The loop's timing (frames, latency, control rate): docs/simulator.md, "Emulators".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.config.control import ServoConfig
from pbvs_companion.control.servo import Motion, VisualServo
from pbvs_companion.gimbal.dynamics import GimbalDynamics
from pbvs_companion.messages import JointAngles, RateCommand
from pbvs_companion.model.camera import Intrinsics, project_point
from pbvs_companion.model.rotation import camera_in_body
from pbvs_companion.report import servo_step_metrics

PositionFn = Callable[[float], NDArray[np.float64]]
DisturbanceFn = Callable[[float], NDArray[np.float64]]
_JOINT_RATE_HZ = 100.0  # the gimbal's joint-angle stream (gimbal emulator default)
DEFAULT_INTRINSICS = Intrinsics(2058.9, 2058.9, 959.5, 539.5)


@dataclass(slots=True)
class ServoRun:
    t_s: NDArray[np.float64]
    error_px: NDArray[np.float64]  # (n, 2) true pixel error at each step
    rate_cmd_rad_s: NDArray[np.float64]  # (n, 2)


def pointing_joints(p_uav_ned_m: NDArray[np.float64]) -> tuple[float, float, float]:
    """Joint angles (level body, yaw 0) that put the landmark at the NED origin on the optical axis."""
    d = -np.asarray(p_uav_ned_m, dtype=float)
    return math.atan2(d[1], d[0]), -math.atan2(d[2], math.hypot(d[0], d[1])), 0.0


def true_pixel(
    p_uav_ned_m: NDArray[np.float64], joints_rad: NDArray[np.float64], intrinsics: Intrinsics
) -> tuple[float, float]:
    """The landmark's raw pixel for a level, north-facing UAV at ``p_uav_ned_m``."""
    R_nc = camera_in_body(*joints_rad)
    return project_point(R_nc.T @ (-np.asarray(p_uav_ned_m, dtype=float)), intrinsics)


def simulate_servo(
    position: PositionFn,
    duration_s: float,
    *,
    intrinsics: Intrinsics = DEFAULT_INTRINSICS,
    initial_joints_rad: tuple[float, float, float] | None = None,
    feed_motion: bool = True,
    seed: int = 0,
    joint_delay_s: float | None = None,
    disturbance_rad: DisturbanceFn | None = None,
    config: ServoConfig | None = None,
    joint_rate_hz: float = _JOINT_RATE_HZ,
    joint_resolution_rad: float = 0.0,
    exposure_joints_from_samples: bool = False,
) -> ServoRun:
    """Run the controller in closed loop with the shared plant; returns the true error trace.

    Frames at 30 Hz reach the controller 60 ms later with 0.3 px of noise; the controller runs at
    100 Hz, fed (if ``feed_motion``) the velocity with 0.1 m/s of noise and the height 0.1 m off.
    Joint angles: the plant's of that instant, or with ``joint_delay_s`` samples at ``joint_rate_hz``
    that reach the controller that late (as the daemon gets them), rounded to ``joint_resolution_rad``
    (SIYI reports 0.1 deg). ``disturbance_rad(t)``: a joint
    offset the camera and encoders see and the plant does not (servo-step's knock). A detection's
    joints at exposure are the plant's then, or with ``exposure_joints_from_samples`` (and
    ``joint_delay_s``) the servo's own from the samples delivered, as the daemon's are.
    """
    fps, latency_s, control_hz, sim_hz = 30.0, 0.060, 100.0, 1000.0
    pixel_noise_px, velocity_noise_m_s, height_error_m = 0.3, 0.1, 0.1
    rng = np.random.default_rng(seed)
    cfg = config or ServoConfig()
    servo = VisualServo(cfg, intrinsics)
    plant = GimbalDynamics(max_rate_rad_s=math.radians(cfg.max_rate_deg_s))
    plant.set_angles(initial_joints_rad or pointing_joints(position(0.0)))
    dt = 1.0 / sim_hz
    n = round(duration_s * sim_hz)
    frame_every = round(sim_hz / fps)
    control_every = round(sim_hz / control_hz)
    latency_steps = round(latency_s * sim_hz)
    pending: list[tuple[int, int, tuple[float, float], JointAngles]] = []  # (deliver_step, t_ns, px, joints)
    samples: list[tuple[int, JointAngles]] = []  # joint samples in flight: (deliver_step, sample)
    delivered: JointAngles | None = None
    history: list[JointAngles] = []  # the samples delivered, in time order
    command = np.zeros(3)
    ts = np.zeros(n)
    errs = np.zeros((n, 2))
    cmds = np.zeros((n, 2))
    for k in range(n):
        t = k * dt
        t_ns = round(t * 1e9)
        p = position(t)
        actual = plant.angles_rad if disturbance_rad is None else plant.angles_rad + disturbance_rad(t)
        joints = JointAngles(t_ns, float(actual[0]), float(actual[1]), float(actual[2]))
        u, v = true_pixel(p, actual, intrinsics)
        if joint_delay_s is not None:
            if k % round(sim_hz / joint_rate_hz) == 0:
                samples.append((k + round(joint_delay_s * sim_hz), _rounded(joints, joint_resolution_rad)))
            while samples and samples[0][0] <= k:
                delivered = samples.pop(0)[1]
                history.append(delivered)
        if k % frame_every == 0:
            noisy = (u + rng.normal(0.0, pixel_noise_px), v + rng.normal(0.0, pixel_noise_px))
            pending.append((k + latency_steps, t_ns, noisy, joints))
        while pending and pending[0][0] <= k:
            _, t_exp, px, j_exp = pending.pop(0)
            at_exposure = servo.joints_at_exposure(history, t_exp) if exposure_joints_from_samples else (j_exp, 0.0)
            if at_exposure is not None:
                servo.on_detection(t_exp, px, *at_exposure)
        if k % control_every == 0:
            motion = Motion()
            if feed_motion:
                vel = (position(t + 1e-3) - position(t - 1e-3)) / 2e-3 + rng.normal(0.0, velocity_noise_m_s, 3)
                motion = Motion(velocity_ned_m_s=tuple(vel), height_above_landmark_m=float(-p[2] + height_error_m))
            out = servo.command(t_ns, joints if joint_delay_s is None else delivered or joints, motion)
            servo.note_sent(t_ns, out.command if out is not None else RateCommand(0.0, 0.0))
            command = (
                np.zeros(3)
                if out is None
                else np.array([out.command.yaw_rate_rad_s, out.command.pitch_rate_rad_s, 0.0])
            )
        ts[k] = t
        errs[k] = (u - intrinsics.cx_px, v - intrinsics.cy_px)
        cmds[k] = command[:2]
        plant.step(command, dt)
    return ServoRun(ts, errs, cmds)


def _rounded(joints: JointAngles, resolution_rad: float) -> JointAngles:
    if resolution_rad <= 0.0:
        return joints
    q = resolution_rad
    return JointAngles(
        joints.t_ns, round(joints.yaw_rad / q) * q, round(joints.pitch_rad / q) * q, round(joints.roll_rad / q) * q
    )


@dataclass(slots=True)
class StepMetrics:
    settle_s: float  # time after the step until |e| stays within the band (inf: never)
    overshoot_px: float  # largest excursion past zero, against the step's direction
    overshoot_fraction: float


def step_response(
    step_px: float = 100.0, band_px: float = 5.0, axis: int = 0, **kwargs: object
) -> tuple[ServoRun, StepMetrics]:
    """A hovering UAV (3.5 m up, 10 m south of the landmark), the gimbal turned so the landmark sits ``step_px`` off.

    Judged by :func:`pbvs_companion.report.servo_step_metrics`, as the simulator's servo-step is.
    """
    p0 = np.array([-10.0, 0.0, -3.5])
    intr: Intrinsics = kwargs.get("intrinsics", DEFAULT_INTRINSICS)  # type: ignore[assignment]
    joints = np.array(pointing_joints(p0))
    # Turn one joint until the landmark sits exactly step_px off along ``axis`` (secant iterations).
    centre = (intr.cx_px, intr.cy_px)[axis]
    offset = math.atan(step_px / intr.fx_px)
    for _ in range(4):
        trial = joints.copy()
        trial[axis] -= offset
        achieved = true_pixel(p0, trial, intr)[axis] - centre
        offset *= step_px / achieved
    joints[axis] -= offset
    yaw, pitch, roll = (float(a) for a in joints)
    run = simulate_servo(lambda _t: p0, 1.0, initial_joints_rad=(yaw, pitch, roll), **kwargs)  # type: ignore[arg-type]
    step_uv = (step_px, 0.0) if axis == 0 else (0.0, step_px)
    m = servo_step_metrics(run.t_s, run.error_px, 0.0, band_px, step_px=step_uv)
    if not m.measured or m.overshoot is None:
        raise RuntimeError(f"servo step not measured: {m.reason}")
    settle = math.inf if m.settle_s is None else m.settle_s
    return run, StepMetrics(settle, m.overshoot * abs(step_px), m.overshoot)


def kicked_hover(
    step_px: float = 100.0, band_px: float = 5.0, kick_s: float = 0.02, kick_at_s: float = 1.0, **kwargs: object
) -> tuple[ServoRun, StepMetrics]:
    """servo-step on the servo law alone: a hover locked on the landmark, the yaw joint knocked at
    ``kick_at_s`` (over ``kick_s``) so the landmark jumps ``step_px`` right; judged over 1 s (as the
    servo-step scenario's ``window_s``). The
    frames expose every 33 ms from 0 s: the knock's phase against them is ``kick_at_s``'s."""
    p0 = np.array([-10.0, 0.0, -3.5])
    intr: Intrinsics = kwargs.get("intrinsics", DEFAULT_INTRINSICS)  # type: ignore[assignment]
    joints = pointing_joints(p0)
    d_yaw = -math.atan(step_px / intr.fx_px) / math.cos(joints[1])

    def knock(t_s: float) -> NDArray[np.float64]:
        s = min(max((t_s - kick_at_s) / kick_s, 0.0), 1.0)
        return np.array([d_yaw * 0.5 * (1.0 - math.cos(math.pi * s)), 0.0, 0.0])

    window_s = 1.0
    run = simulate_servo(
        lambda _t: p0,
        kick_at_s + window_s,
        initial_joints_rad=joints,
        disturbance_rad=knock,
        **kwargs,  # type: ignore[arg-type]
    )
    # Judged as the daemon's detections are: at the frames' exposures.
    frames = slice(0, None, round(1000.0 / 30.0))
    m = servo_step_metrics(
        run.t_s[frames], run.error_px[frames], kick_at_s, band_px, step_px=(step_px, 0.0), window_s=window_s
    )
    if not m.measured or m.overshoot is None:
        raise RuntimeError(f"servo step not measured: {m.reason}")
    return run, StepMetrics(math.inf if m.settle_s is None else m.settle_s, m.overshoot * step_px, m.overshoot)


def flyby(
    speed_m_s: float = 2.0,
    closest_m: float = 10.0,
    height_m: float = 3.5,
    half_length_m: float = 20.0,
    **kwargs: object,
) -> ServoRun:
    """A UAV flying east at ``speed_m_s`` past the landmark, ``closest_m`` north of it."""

    def position(t_s: float) -> NDArray[np.float64]:
        return np.array([closest_m, -half_length_m + speed_m_s * t_s, -height_m])

    return simulate_servo(position, 2.0 * half_length_m / speed_m_s, **kwargs)  # type: ignore[arg-type]

"""The emulator's device model with time passed in: sensors, plant, timeout, clock, jitter."""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.config.gimbal import GimbalEmulatorConfig
from pbvs_companion.gimbal import protocol as p
from pbvs_companion.gimbal.dynamics import GimbalDynamics
from pbvs_companion.messages import AngleCommand, RateCommand
from pbvs_companion.model.atmosphere import altitude_pressure_pa
from pbvs_companion.model.declination import magnetic_field_ned_ut
from pbvs_companion.model.rotation import body_to_ned, camera_in_body, skew
from pbvs_companion.sim.gimbal_emulator import EmulatorCore, default_truth
from pbvs_companion.sim.gimbal_sensors import BodyState, SensorErrors, SensorModel, StaticMount, camera_kinematics

G = 9.80665
DATE = dt.date(2026, 6, 1)
QUIET = GimbalEmulatorConfig(
    accel_noise_m_s2=0.0, gyro_noise_deg_s=0.0, mag_noise_ut=0.0, baro_noise_pa=0.0, seed=0, date=DATE
)


def _core(config: GimbalEmulatorConfig = QUIET, **kwargs: object) -> EmulatorCore:
    return EmulatorCore(
        config,
        command_timeout_ms=200.0,
        truth=kwargs.pop("truth", default_truth(config)),  # type: ignore[arg-type]
        start_ns=1_000_000_000,
        **kwargs,  # type: ignore[arg-type]
    )


def _decode(core: EmulatorCore) -> list[p.Event]:
    return p.Decoder().feed(core.take_output())


@dataclass(frozen=True)
class Tumbling:
    """A body turning about a fixed axis at a fixed rate, for the gyro test."""

    omega_b: tuple[float, float, float] = (0.3, -0.2, 0.5)

    def rotation_nb(self, t_s: float) -> np.ndarray:
        w = np.asarray(self.omega_b)
        angle = np.linalg.norm(w) * t_s
        k = skew(w / np.linalg.norm(w))
        return body_to_ned(0.1, 0.2, 0.3) @ (np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k)

    def body_state(self, t_s: float) -> BodyState:
        return BodyState(self.rotation_nb(t_s), np.asarray(self.omega_b), np.zeros(3), 26.0, 119.0, 20.0)


def test_gyro_is_the_camera_rate_from_body_and_joint_motion() -> None:
    truth = Tumbling()
    joints = np.array([0.4, -0.6, 0.2])
    rates = np.array([0.5, -0.3, 0.7])
    t, h = 1.0, 1e-6

    def rotation_nc(tt: float) -> np.ndarray:
        q = joints + rates * (tt - t)
        return truth.rotation_nb(tt) @ camera_in_body(*q)

    _, omega_c = camera_kinematics(truth.body_state(t), joints, rates)
    # d(R_nc)/dt = R_nc [omega_c]x, so omega_c is the vee of R_nc^T dR/dt.
    W = rotation_nc(t).T @ (rotation_nc(t + h) - rotation_nc(t - h)) / (2 * h)
    np.testing.assert_allclose(omega_c, [W[2, 1], W[0, 2], W[1, 0]], atol=1e-6)


def test_level_forward_camera_feels_gravity_along_image_up() -> None:
    model = SensorModel(SensorErrors(), DATE, np.random.default_rng(0))
    body = StaticMount(26.0, 119.0, 10.0).body_state(0.0)
    R_nc, omega_c = camera_kinematics(body, np.zeros(3), np.zeros(3))
    accel, gyro, mag = model.imu(body, R_nc, omega_c)
    # Joints at zero look forward, level: image down (+y) is body down, so specific force is -g on y.
    np.testing.assert_allclose(accel, [0.0, -G, 0.0], atol=1e-9)
    np.testing.assert_allclose(gyro, 0.0, atol=1e-12)
    field = np.asarray(magnetic_field_ned_ut(26.0, 119.0, DATE, 10.0))
    np.testing.assert_allclose(mag, R_nc.T @ field, atol=1e-9)
    # Forward is north: the optical axis (z) sees the north component of the field.
    assert mag[2] == pytest.approx(field[0])


def test_static_core_outputs_match_truth_at_every_rate() -> None:
    cfg = QUIET.model_copy(update={"initial_joints_deg": (30.0, -45.0, 0.0), "mount_heading_deg": 90.0})
    core = _core(cfg)
    core.advance(1_000_000_000 + 1_000_000_000)  # one second
    events = _decode(core)
    counts = {t: sum(isinstance(e, t) for e in events) for t in (p.WireImu, p.WireBaro, p.WireJoints, p.WireStatus)}
    # Samples at t = 0 and t = 1 s inclusive.
    assert counts == {p.WireImu: 201, p.WireBaro: 51, p.WireJoints: 101, p.WireStatus: 11}
    imu = next(e for e in events if isinstance(e, p.WireImu))
    R_nc = body_to_ned(0.0, 0.0, math.radians(90.0)) @ camera_in_body(math.radians(30.0), math.radians(-45.0), 0.0)
    np.testing.assert_allclose(imu.accel_m_s2, R_nc.T @ [0.0, 0.0, -G], atol=1e-5)
    baro = next(e for e in events if isinstance(e, p.WireBaro))
    assert baro.pressure_pa == pytest.approx(altitude_pressure_pa(10.0 + 3.5), abs=0.01)
    status = next(e for e in events if isinstance(e, p.WireStatus))
    assert status.mode == p.GimbalMode.HOLD
    assert status.error_flags & p.ErrorFlag.CLOCK_RESET
    assert status.command_age_ms == math.inf


def test_rate_command_integrates_then_times_out_to_hold() -> None:
    core = _core()
    t0 = 1_000_000_000
    rate = math.radians(20.0)
    for k in range(50):  # 1 s of 50 Hz commands
        core.receive(p.encode(RateCommand(rate, -rate / 2)), t0 + k * 20_000_000)
    assert core.mode == p.GimbalMode.RATE
    core.advance(t0 + 1_000_000_000)
    yaw, pitch, _ = np.degrees(core.dynamics.angles_rad)
    # 1 s at 20 deg/s less tau (40 ms) of lag.
    assert yaw == pytest.approx(20.0 * 0.96, abs=0.3)
    assert pitch == pytest.approx(-45.0 - 10.0 * 0.96, abs=0.3)
    core.advance(t0 + 1_400_000_000)  # > 200 ms after the last command (t = 0.98 s)
    assert core.mode == p.GimbalMode.HOLD
    assert core.error_flags & p.ErrorFlag.COMMAND_TIMEOUT
    core.advance(t0 + 1_600_000_000)  # the 40 ms lag has decayed
    held = core.dynamics.angles_rad.copy()
    core.advance(t0 + 3_000_000_000)
    np.testing.assert_allclose(core.dynamics.angles_rad, held, atol=1e-5)
    statuses = [e for e in _decode(core) if isinstance(e, p.WireStatus)]
    assert statuses[-1].error_flags & p.ErrorFlag.COMMAND_TIMEOUT
    assert statuses[-1].command_age_ms == pytest.approx(2020.0, abs=1.0)


def test_a_pose_sampled_late_is_the_plant_at_its_instant_not_now() -> None:
    """The simulated camera asks for its pose at the exposure; a late event loop may already have
    run the plant 40 ms past it. A 1 s gimbal freeze left the loop that late once, and at the
    servo's 160 deg/s the frame showed the camera 5.7 deg from its exposure's attitude: a fix
    1.3 m off that claimed 0.08 m (docs/faults.md)."""
    slewing, late = _core(), _core()
    t0 = 1_000_000_000
    for core in (slewing, late):
        core.receive(p.encode(RateCommand(math.radians(150.0), math.radians(-40.0))), t0)
    exposure_ns = t0 + 100_000_000
    slewing.advance(exposure_ns)
    late.advance(exposure_ns + 40_000_000)  # the loop ran the device first
    t_s = (exposure_ns - t0) * 1e-9
    on_time, _ = slewing.joints_rad(t_s)
    then, rates = late.joints_rad(t_s, at_ns=exposure_ns)
    now, _ = late.joints_rad(t_s)
    np.testing.assert_allclose(then, on_time, atol=math.radians(0.01))
    np.testing.assert_allclose(rates, slewing.dynamics.rates_rad_s, atol=math.radians(0.1))
    assert math.degrees(abs(now[0] - on_time[0])) > 5.0  # what the camera was given before


def test_angle_command_and_off_mode() -> None:
    core = _core()
    t0 = 1_000_000_000
    core.receive(p.encode(AngleCommand(math.radians(-170.0), math.radians(-10.0))), t0)
    core.advance(t0 + 3_000_000_000)
    assert np.degrees(core.dynamics.angles_rad[:2]) == pytest.approx([-170.0, -10.0], abs=0.1)
    core.receive(p.encode(p.SetMode(p.GimbalMode.OFF)), t0 + 3_000_000_000)
    core.receive(p.encode(RateCommand(1.0, 1.0)), t0 + 3_000_000_000)
    before = core.dynamics.angles_rad.copy()
    core.advance(t0 + 4_000_000_000)
    assert core.mode == p.GimbalMode.OFF
    np.testing.assert_array_equal(core.dynamics.angles_rad, before)


def test_mcu_clock_wraps_and_drifts() -> None:
    cfg = QUIET.model_copy(update={"mcu_clock_start_us": 2**32 - 500_000, "mcu_clock_drift_ppm": 200.0})
    core = _core(cfg)
    core.advance(1_000_000_000 + 1_000_000_000)
    stamps = [e.t_mcu_us for e in _decode(core) if isinstance(e, p.WireImu)]
    assert stamps[0] == 2**32 - 500_000
    assert stamps[-1] == (2**32 - 500_000 + 1_000_200) % 2**32
    assert min(stamps) < 600_000  # wrapped
    assert core.host_ns_of_mcu(core.mcu_us(1_700_000_000)) == pytest.approx(1_700_000_000, abs=1000)


def test_jitter_hook_moves_encoders_and_gyro() -> None:
    amp, freq = math.radians(2.0), 5.0

    def jitter(t_s: float) -> tuple[float, float, float]:
        return (0.0, amp * math.sin(2 * math.pi * freq * t_s), 0.0)

    core = _core(jitter=jitter)
    core.advance(1_000_000_000 + 50_000_000)  # t = 50 ms: sin(pi/2) = 1, pitch rate 0
    events = _decode(core)
    joints = [e for e in events if isinstance(e, p.WireJoints)]
    assert math.degrees(joints[-1].pitch_rad) == pytest.approx(-45.0 + 2.0, abs=1e-3)
    imu0 = next(e for e in events if isinstance(e, p.WireImu))  # t = 0: peak pitch rate
    assert np.linalg.norm(imu0.gyro_rad_s) == pytest.approx(amp * 2 * math.pi * freq, rel=1e-3)


def test_an_exact_jitter_rate_is_taken_over_the_difference() -> None:
    # The simulator knows its jitter's derivative: the gyro then carries exactly that rate. A rate
    # model that disagrees with the angle model on purpose (twice the true rate) shows which is used.
    amp, freq = math.radians(2.0), 5.0

    def jitter(t_s: float) -> tuple[float, float, float]:
        return (0.0, amp * math.sin(2 * math.pi * freq * t_s), 0.0)

    def doubled_rate(t_s: float) -> tuple[float, float, float]:
        return (0.0, 2.0 * amp * 2 * math.pi * freq * math.cos(2 * math.pi * freq * t_s), 0.0)

    core = _core(jitter=jitter, jitter_rate=doubled_rate)
    core.advance(1_000_000_000)
    imu0 = next(e for e in _decode(core) if isinstance(e, p.WireImu))  # t = 0: peak pitch rate
    assert np.linalg.norm(imu0.gyro_rad_s) == pytest.approx(2.0 * amp * 2 * math.pi * freq, rel=1e-6)


@settings(max_examples=40, deadline=None)
@given(
    cmd=st.tuples(*(st.floats(-6.0, 6.0) for _ in range(3))),
    rate0=st.tuples(*(st.floats(-3.0, 3.0) for _ in range(3))),
    pieces=st.integers(1, 7),
)
def test_the_plant_step_is_the_closed_form_however_time_is_sliced(cmd, rate0, pieces) -> None:
    # First-order lag towards the clipped command, integrated exactly: one 30 ms step and the same
    # span in pieces agree, and both are the closed form (no axis reaches a stop here).
    tau, limit, span = 0.04, math.radians(180.0), 0.03
    whole, sliced = GimbalDynamics(tau_s=tau), GimbalDynamics(tau_s=tau)
    for dyn in (whole, sliced):
        dyn.set_angles((0.0, -0.5, 0.0))
        dyn.rates_rad_s = np.array(rate0)
    whole.step(cmd, span)
    for _ in range(pieces):
        sliced.step(cmd, span / pieces)
    target = np.clip(cmd, -limit, limit)
    decay = math.exp(-span / tau)
    rate = target + (np.array(rate0) - target) * decay
    angle = np.array([0.0, -0.5, 0.0]) + target * span + (np.array(rate0) - target) * tau * (1 - decay)
    for dyn in (whole, sliced):
        np.testing.assert_allclose(dyn.rates_rad_s, rate, atol=1e-12)
        np.testing.assert_allclose(dyn.angles_rad, angle, atol=1e-12)


def test_the_plant_stops_at_its_joint_limits() -> None:
    dyn = GimbalDynamics(tau_s=0.0)
    dyn.set_angles((0.0, math.radians(40.0), 0.0))
    dyn.step((0.0, math.radians(100.0), 0.0), 0.1)  # would pass the 45 deg stop by 5 deg
    assert math.degrees(dyn.angles_rad[1]) == pytest.approx(45.0)
    assert dyn.rates_rad_s[1] == 0.0
    dyn.step((0.0, math.radians(-100.0), 0.0), 0.01)  # off the stop again
    assert math.degrees(dyn.angles_rad[1]) == pytest.approx(44.0)


def test_garbage_from_host_is_counted_and_flagged() -> None:
    core = _core()
    core.receive(b"\xa5\x5a\x03\x01\x81\x00\x00\x00\x00\x00\x00" + b"\xff" * 20, 1_000_000_000)
    core.advance(1_000_000_000 + 100_000_000)
    statuses = [e for e in _decode(core) if isinstance(e, p.WireStatus)]
    assert statuses[-1].rx_bad_frames >= 1
    assert any(s.error_flags & p.ErrorFlag.RX_ERRORS for s in statuses)
    assert core.counters.rx_bad_frames >= 1


def test_host_stall_skips_instead_of_bursting_seconds_of_samples() -> None:
    core = _core(max_catch_up_s=0.25)
    core.advance(1_000_000_000 + 5_000_000_000)  # a 5 s stall
    imu = [e for e in _decode(core) if isinstance(e, p.WireImu)]
    assert core.counters.overruns == 1
    assert 40 <= len(imu) <= 60  # only the last 250 ms are caught up


def test_static_mount_default_site_follows_landmark() -> None:
    truth = default_truth(GimbalEmulatorConfig(mount_height_m=4.0), (10.0, 20.0, 100.0))
    assert isinstance(truth, StaticMount)
    state = truth.body_state(12.0)
    assert (state.lat_deg, state.lon_deg, state.alt_m) == (10.0, 20.0, 104.0)
    np.testing.assert_allclose(state.R_nb, np.eye(3), atol=1e-12)

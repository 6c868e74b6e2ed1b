"""The joints_fc camera attitude (estimation/fc_attitude.py): composition, frames, sigmas, timing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.config.estimation import AttitudeConfig
from pbvs_companion.estimation import quaternion as quat
from pbvs_companion.estimation.fc_attitude import FcAttitudeEstimator, compose, heading_sigma_rad
from pbvs_companion.messages import GimbalAttitude, VehicleQuaternion
from pbvs_companion.model.rotation import camera_angles

_MS = 1_000_000
_CONFIG = AttitudeConfig(mode="joints_fc")
angle = st.floats(-math.pi, math.pi)
small = st.floats(-0.5, 0.5)
pitch = st.floats(-1.5, -0.05)


def _axis_angle(axis: tuple[float, float, float], angle_rad: float) -> np.ndarray:
    """Rodrigues' rotation matrix, written out: the brute force the composition is checked against."""
    k = np.asarray(axis, dtype=float)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle_rad) * K + (1.0 - math.cos(angle_rad)) * K @ K


def _brute_r_nc(yaw_total: float, pitch_up: float, roll: float) -> np.ndarray:
    """Camera axes (x right, y down, z forward) turned by yaw about down, pitch about right, roll about forward."""
    # The camera looking along the body's nose: its z is north, its x east, its y down.
    forward = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    R_z = _axis_angle((0.0, 0.0, 1.0), yaw_total)
    R_y = _axis_angle((0.0, 1.0, 0.0), pitch_up)
    R_x = _axis_angle((1.0, 0.0, 0.0), roll)
    return R_z @ R_y @ R_x @ forward


def _q_nb(roll: float, pitch_b: float, yaw: float) -> np.ndarray:
    R = _axis_angle((0.0, 0.0, 1.0), yaw) @ _axis_angle((0.0, 1.0, 0.0), pitch_b) @ _axis_angle((1.0, 0.0, 0.0), roll)
    return quat.from_matrix(R)


@settings(max_examples=60, deadline=None)
@given(angle, small, small, angle, pitch, small)
def test_horizon_tilt_and_vehicle_yaw_take_only_the_fc_heading(v_yaw, v_roll, v_pitch, g_yaw, g_pitch, g_roll):
    gimbal = GimbalAttitude(0, g_roll, g_pitch, g_yaw, tilt_frame="horizon", yaw_frame="vehicle")
    R = compose(gimbal, _q_nb(v_roll, v_pitch, v_yaw))
    np.testing.assert_allclose(R, _brute_r_nc(v_yaw + g_yaw, g_pitch, g_roll), atol=1e-9)
    # The FC's roll and pitch never enter a horizon-referenced tilt.
    _, tilt, _ = camera_angles(R)
    assert tilt == pytest.approx(math.pi / 2 + g_pitch, abs=1e-6)
    R_level = compose(gimbal, _q_nb(0.0, 0.0, v_yaw))
    np.testing.assert_allclose(R, R_level, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(angle, small, small, angle, pitch, small)
def test_earth_yaw_ignores_the_fc_and_joints_take_the_whole_body(v_yaw, v_roll, v_pitch, g_yaw, g_pitch, g_roll):
    q_nb = _q_nb(v_roll, v_pitch, v_yaw)
    earth = GimbalAttitude(0, g_roll, g_pitch, g_yaw, tilt_frame="horizon", yaw_frame="earth")
    np.testing.assert_allclose(compose(earth, q_nb), _brute_r_nc(g_yaw, g_pitch, g_roll), atol=1e-9)
    joints = GimbalAttitude(0, g_roll, g_pitch, g_yaw, tilt_frame="vehicle", yaw_frame="vehicle")
    R_nb = quat.to_matrix(q_nb)
    np.testing.assert_allclose(compose(joints, q_nb), R_nb @ _brute_r_nc(g_yaw, g_pitch, g_roll), atol=1e-9)


def test_an_undefined_frame_pair_is_counted_not_guessed():
    est = FcAttitudeEstimator(_CONFIG)
    est.on_vehicle(VehicleQuaternion(0, (1.0, 0.0, 0.0, 0.0)))
    est.on_vehicle(VehicleQuaternion(20 * _MS, (1.0, 0.0, 0.0, 0.0)))
    assert est.on_gimbal(GimbalAttitude(10 * _MS, 0.0, -0.5, 0.0, tilt_frame="vehicle", yaw_frame="earth")) == []
    assert est.unsupported == 1
    assert est.history.rotation_at(10 * _MS) is None


@settings(max_examples=40, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(0.05, 0.95))
def test_the_fc_attitude_is_slerped_to_the_gimbal_sample(yaw0, fraction):
    """The FC turns 0.2 rad between two samples 20 ms apart: a gimbal sample between gets the slerp."""
    est = FcAttitudeEstimator(_CONFIG)
    # The FC's own yaw rate with it (ATTITUDE_QUATERNION's yawspeed), as an EKF reports it.
    est.on_vehicle(VehicleQuaternion(0, tuple(_q_nb(0.0, 0.0, yaw0)), (0.0, 0.0, 10.0)))
    est.on_vehicle(VehicleQuaternion(20 * _MS, tuple(_q_nb(0.0, 0.0, yaw0 + 0.2)), (0.0, 0.0, 10.0)))
    t_ns = round(fraction * 20 * _MS)
    (att,) = est.on_gimbal(GimbalAttitude(t_ns, 0.0, -0.6, 0.3))
    expected = yaw0 + 0.2 * t_ns / (20 * _MS) + 0.3
    assert math.remainder(att.azimuth_rad - expected, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)


def test_a_gimbal_sample_past_the_newest_fc_sample_waits_and_is_never_extrapolated():
    est = FcAttitudeEstimator(_CONFIG)
    est.on_vehicle(VehicleQuaternion(0, (1.0, 0.0, 0.0, 0.0)))
    assert est.on_gimbal(GimbalAttitude(15 * _MS, 0.0, -0.6, 0.0)) == []
    assert est.history.rotation_at(15 * _MS) is None
    assert est.vehicle_at(15 * _MS) is None  # one millisecond past the newest is already refused
    (att,) = est.on_vehicle(VehicleQuaternion(20 * _MS, (1.0, 0.0, 0.0, 0.0)))
    assert att.t_ns == 15 * _MS
    # The history itself refuses an exposure more than its bound past its newest sample.
    assert est.history.rotation_at(15 * _MS + est.history.max_extrapolation_ns) is not None
    assert est.history.rotation_at(15 * _MS + est.history.max_extrapolation_ns + 1) is None


def test_a_gimbal_sample_the_fc_stream_never_reaches_is_dropped():
    est = FcAttitudeEstimator(_CONFIG)
    est.on_vehicle(VehicleQuaternion(0, (1.0, 0.0, 0.0, 0.0)))
    for i in range(1, 40):
        est.on_gimbal(GimbalAttitude(i * 20 * _MS, 0.0, -0.6, 0.0))
    assert est.dropped > 0
    assert est.composed == 0


def _sigmas(rate_rad_s: float, compass_variance: float = 0.0, config: AttitudeConfig = _CONFIG):
    est = FcAttitudeEstimator(config)
    for i in range(3):
        est.on_vehicle(VehicleQuaternion(i * 20 * _MS, (1.0, 0.0, 0.0, 0.0), compass_variance=compass_variance))
    est.on_gimbal(GimbalAttitude(0, 0.0, -0.6, 0.0))
    (att,) = est.on_gimbal(GimbalAttitude(20 * _MS, 0.0, -0.6 + rate_rad_s * 0.02, rate_rad_s * 0.02))
    return att


def test_sigma_is_the_fc_heading_the_gimbal_resolution_and_the_timing_in_quadrature():
    still = _sigmas(0.0)
    assert still.sigma_azimuth_rad == pytest.approx(math.hypot(math.radians(1.0), math.radians(0.1)))
    assert still.sigma_tilt_rad == pytest.approx(math.radians(0.1))
    turning = _sigmas(1.0)  # 1 rad/s about both axes, 5 ms timing sigma
    assert turning.sigma_tilt_rad == pytest.approx(math.hypot(math.radians(0.1), 0.005), rel=1e-3)
    assert turning.sigma_azimuth_rad > still.sigma_azimuth_rad


@given(st.floats(0.0, 5.0), st.floats(0.0, 5.0))
def test_sigma_grows_with_rate_and_compass_variance(a, b):
    lo, hi = min(a, b), max(a, b)
    assert _sigmas(hi).sigma_tilt_rad >= _sigmas(lo).sigma_tilt_rad - 1e-12
    assert heading_sigma_rad(_CONFIG, hi) >= heading_sigma_rad(_CONFIG, lo)
    assert heading_sigma_rad(_CONFIG, 0.3) == pytest.approx(math.radians(1.0))
    assert heading_sigma_rad(_CONFIG, 1.0) == pytest.approx(math.radians(2.0))
    assert _sigmas(0.0, compass_variance=1.0).sigma_azimuth_rad == pytest.approx(
        math.hypot(math.radians(2.0), math.radians(0.1))
    )


def test_samples_stamped_a_nanosecond_apart_do_not_make_a_rate_of_their_quantisation():
    # A burst of datagrams is stamped 1 ns apart: one 0.1 deg step between them is no 10^5 deg/s
    # turn, and the azimuth sigma stays near the FC's heading (it once reached 341 835 deg).
    est = FcAttitudeEstimator(_CONFIG)
    for i in range(3):
        est.on_vehicle(VehicleQuaternion(i * 20 * _MS, (1.0, 0.0, 0.0, 0.0)))
    est.on_gimbal(GimbalAttitude(10 * _MS, 0.0, -0.6, 0.0))
    (att,) = est.on_gimbal(GimbalAttitude(10 * _MS + 1, 0.0, -0.6, math.radians(0.1)))
    assert att.sigma_azimuth_rad < math.radians(1.2)
    assert att.sigma_tilt_rad < math.radians(0.2)


def _camera_azimuths(est: FcAttitudeEstimator, vehicle: list[tuple[int, float, float]]) -> np.ndarray:
    """The composed camera azimuth at each FC sample ``(t_ns, reported yaw, yaw rate)``: a level FC,
    the gimbal looking along the nose, 30 deg down."""
    out = []
    for t_ns, yaw, rate in vehicle:
        est.on_vehicle(VehicleQuaternion(t_ns, tuple(_q_nb(0.0, 0.0, yaw)), (0.0, 0.0, rate)))
        for att in est.on_gimbal(GimbalAttitude(t_ns - 5 * _MS, 0.0, math.radians(-30.0), 0.0)):
            out.append(att.azimuth_rad)
    return np.unwrap(np.array(out))


def test_the_fc_headings_white_noise_is_not_taken_for_camera_motion():
    # 0.3 deg of white noise per 50 Hz sample on a still vehicle's heading was, composed as
    # reported, 0.3 deg (10 px at 2059 px focal length) of camera turn between samples: the
    # tracker's frame-to-frame rotation and the servo's hover wandered 4-6 px with it.
    rng = np.random.default_rng(3)
    still = [(i * 20 * _MS, 0.7 + math.radians(0.3) * rng.standard_normal(), 0.0) for i in range(1, 251)]
    azimuth = _camera_azimuths(FcAttitudeEstimator(_CONFIG), still)[50:]  # after the first second
    assert np.degrees(np.std(np.diff(azimuth))) < 0.05
    # The heading itself still follows the FC's (its bias is the FC's, counted in the sigma).
    assert abs(np.degrees(np.mean(azimuth) - 0.7)) < 0.1
    as_reported = _camera_azimuths(
        FcAttitudeEstimator(AttitudeConfig(mode="joints_fc", fc_heading_smoothing_s=0.0)), still
    )
    assert np.degrees(np.std(np.diff(as_reported[50:]))) > 0.2


def test_the_smoothed_heading_follows_a_turn_by_the_fcs_yaw_rate():
    # A 30 deg/s turn reported with its yawspeed: no lag behind the FC's heading.
    rate = math.radians(30.0)
    turn = [(i * 20 * _MS, 0.2 + rate * i * 0.02, rate) for i in range(1, 101)]
    azimuth = _camera_azimuths(FcAttitudeEstimator(_CONFIG), turn)
    expected = np.array([0.2 + rate * (i * 0.02 - 0.005) for i in range(1, 101)])
    np.testing.assert_allclose(azimuth, expected[-len(azimuth) :], atol=math.radians(0.05))

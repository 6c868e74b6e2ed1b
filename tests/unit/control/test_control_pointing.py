"""Pointing geometry: the gimbal aimed at the landmark, the position it aims from, the tracker's predictions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pbvs_companion.control import pointing
from pbvs_companion.estimation.attitude_history import AttitudeHistory
from pbvs_companion.messages import (
    AngleCommand,
    Detection,
    GnssReport,
    HeightEstimate,
    JointAngles,
    PositionEstimate,
    VehicleAttitude,
)
from pbvs_companion.model.camera import Intrinsics
from pbvs_companion.model.geodesy import offset_ne_to_geodetic
from pbvs_companion.model.rotation import camera_to_ned, rot_y

LAT, LON, ALT = 26.054807, 119.198058, 10.0
LANDMARK = (LAT, LON, ALT)
INTRINSICS = Intrinsics(800.0, 800.0, 640.0, 360.0)
_NS = 1_000_000_000


def _at(north_m: float, east_m: float, up_m: float) -> tuple[float, float, float]:
    lat, lon = offset_ne_to_geodetic(LAT, LON, north_m, east_m)
    return lat, lon, ALT + up_m


def _estimate(t_ns: int, position: tuple[float, float, float], sigma_m: float = 0.1) -> PositionEstimate:
    var = sigma_m**2 / 2.0
    return PositionEstimate(t_ns, *position, (1.0, 0.0, 0.0), (var, 0.0, 0.0, var), 0.2, 0.1, 0, True)


def _gnss(h_acc_m: float = 1.0, fix_type: int = 3) -> GnssReport:
    return GnssReport(0, fix_type, 0.8, h_acc_m, 12, *_at(-30.0, 0.0, 20.0))


def test_the_command_aims_the_camera_at_the_landmark_in_the_body_frame() -> None:
    # 10 m south of the landmark, 5 m above it, the aircraft facing east: the landmark is 90 deg
    # to the left, 26.6 deg down.
    vehicle = VehicleAttitude(0, 0.0, 0.0, math.radians(90.0))
    command = pointing.pointing_command(_at(-10.0, 0.0, 5.0), LANDMARK, vehicle, None)
    assert math.degrees(command.yaw_rad) == pytest.approx(-90.0, abs=1e-6)
    assert math.degrees(command.pitch_rad) == pytest.approx(-math.degrees(math.atan2(5.0, 10.0)), abs=1e-6)
    assert command.roll_rad == 0.0


def test_the_barometric_height_replaces_the_positions_altitude() -> None:
    # GNSS's altitude 3 m off, the baro height right: the camera tilts by the height.
    vehicle = VehicleAttitude(0, 0.0, 0.0, 0.0)
    height = HeightEstimate(0, 5.0, 0.1)
    command = pointing.pointing_command(_at(-10.0, 0.0, 8.0), LANDMARK, vehicle, height)
    assert math.degrees(command.yaw_rad) == pytest.approx(0.0, abs=1e-6)
    assert math.degrees(command.pitch_rad) == pytest.approx(-math.degrees(math.atan2(5.0, 10.0)), abs=1e-6)


def test_the_position_comes_from_the_filter_then_a_recent_estimate_then_good_gnss() -> None:
    now = 10 * _NS
    coasting = _at(1.0, 2.0, 3.0)
    recent = _estimate(now - _NS, _at(4.0, 5.0, 6.0))
    old = _estimate(now - 3 * _NS, _at(4.0, 5.0, 6.0))
    assert pointing.pointing_position(now, coasting, recent, _gnss()) == coasting
    assert pointing.pointing_position(now, None, recent, _gnss()) == (recent.lat_deg, recent.lon_deg, recent.alt_m)
    gnss = _gnss()
    assert pointing.pointing_position(now, None, old, gnss) == (gnss.lat_deg, gnss.lon_deg, gnss.alt_m)
    assert pointing.pointing_position(now, None, old, _gnss(h_acc_m=4.0)) is None  # degraded: sweep instead
    assert pointing.pointing_position(now, None, None, _gnss(fix_type=2)) is None
    assert pointing.pointing_position(now, None, None, None) is None


def test_the_coasting_filter_points_only_while_its_sigma_is_a_few_metres() -> None:
    last = _estimate(0, _at(0.0, 0.0, 5.0))
    near = _estimate(_NS, _at(2.0, 0.0, 7.0), sigma_m=2.9)
    assert pointing.coasting_position(near, last) == (near.lat_deg, near.lon_deg, last.alt_m)
    assert pointing.coasting_position(_estimate(_NS, _at(2.0, 0.0, 7.0), sigma_m=3.1), last) is None
    assert pointing.coasting_position(near, None) is None
    assert pointing.coasting_position(None, last) is None


def test_joint_angles_are_interpolated_between_samples_and_held_past_the_ends() -> None:
    joints = [JointAngles(0, 0.0, -1.0, 0.0), JointAngles(100, 1.0, -0.5, 0.2)]
    mid = pointing.joints_at(joints, 25)
    assert mid is not None
    assert (mid.t_ns, mid.yaw_rad, mid.pitch_rad, mid.roll_rad) == pytest.approx((25, 0.25, -0.875, 0.05))
    assert pointing.joints_at(joints, -5) == joints[0]
    assert pointing.joints_at(joints, 500) == joints[-1]
    assert pointing.joints_at([], 0) is None


def test_the_predicted_shift_is_the_cameras_own_rotation_in_pixels() -> None:
    history = AttitudeHistory(2.0)
    R0 = camera_to_ned(0.0, math.radians(30.0), 0.0)
    history.push(0, R0, (0.0, 0.0, 0.0))
    history.push(_NS // 10, R0 @ rot_y(math.radians(2.0)), (0.0, 0.0, 0.0))  # turned right about its y axis
    last = Detection(0, (640.0, 360.0), (), 3, 1.0, "aruco")
    shift = pointing.predicted_shift_px(history, last, _NS // 10, INTRINSICS)
    assert shift is not None
    # A turn to the right moves the landmark left in the image by f tan(2 deg).
    assert shift[0] == pytest.approx(-800.0 * math.tan(math.radians(2.0)), rel=1e-6)
    assert shift[1] == pytest.approx(0.0, abs=1e-6)
    assert pointing.predicted_shift_px(history, last, 2 * _NS, INTRINSICS) is None  # beyond the history


def test_the_landmark_is_expected_where_it_projects_and_nowhere_outside_the_image() -> None:
    nadir = camera_to_ned(0.0, 0.0, 0.0)
    size = (1280, 720)
    px = pointing.expected_landmark_px(_at(0.0, 0.0, 10.0), nadir, LANDMARK, INTRINSICS, size)
    assert px == pytest.approx((640.0, 360.0), abs=1e-3)
    # 1 m east of straight below: 80 px towards the camera's x (east when the azimuth is 0, looking down).
    east = pointing.expected_landmark_px(_at(0.0, -1.0, 10.0), nadir, LANDMARK, INTRINSICS, size)
    assert east is not None
    assert math.hypot(east[0] - 640.0, east[1] - 360.0) == pytest.approx(80.0, rel=1e-3)
    assert pointing.expected_landmark_px(_at(0.0, 50.0, 10.0), nadir, LANDMARK, INTRINSICS, size) is None
    assert pointing.expected_landmark_px(_at(0.0, 0.0, -5.0), nadir, LANDMARK, INTRINSICS, size) is None  # behind


def test_the_camera_displacement_is_the_filters_velocity_over_the_interval() -> None:
    estimate = _estimate(_NS, _at(0.0, 0.0, 5.0))  # 1 m/s north
    height = HeightEstimate(_NS, 5.0, 0.1)
    out = pointing.camera_displacement_ned_m(estimate, height, _NS // 2, _NS)
    assert out is not None
    displacement, height_then_m = out
    np.testing.assert_allclose(displacement, (0.5, 0.0, 0.0))
    assert height_then_m == pytest.approx(5.0)
    assert pointing.camera_displacement_ned_m(estimate, height, 2 * _NS, 3 * _NS) is None  # estimate too old
    assert pointing.camera_displacement_ned_m(estimate, None, _NS // 2, _NS) is None
    assert pointing.camera_displacement_ned_m(estimate, HeightEstimate(_NS, 0.4, 0.1), _NS // 2, _NS) is None


@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 0.5), st.floats(-math.pi, math.pi), st.floats(-1.5, 0.5))
def test_an_angle_becomes_a_saturated_rate_towards_it_the_short_way(yaw, pitch, joint_yaw, joint_pitch):
    max_rate = math.radians(90.0)
    cmd = pointing.angle_to_rate(AngleCommand(yaw, pitch), JointAngles(0, joint_yaw, joint_pitch, 0.0), max_rate)
    yaw_error = math.remainder(yaw - joint_yaw, 2 * math.pi)
    assert abs(cmd.yaw_rate_rad_s) <= max_rate
    assert abs(cmd.pitch_rate_rad_s) <= max_rate
    if abs(yaw_error) < math.pi - 1e-9:  # exactly half a turn either way is as short
        assert cmd.yaw_rate_rad_s * yaw_error >= 0.0  # never the long way round
    assert cmd.pitch_rate_rad_s * (pitch - joint_pitch) >= 0.0
    if abs(yaw_error) * pointing.ANGLE_TO_RATE_GAIN_PER_S < max_rate:
        assert cmd.yaw_rate_rad_s == pytest.approx(pointing.ANGLE_TO_RATE_GAIN_PER_S * yaw_error, abs=1e-9)

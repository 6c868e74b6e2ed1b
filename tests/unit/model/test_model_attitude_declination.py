"""Paper Eq. 8-10 attitude, the WMM declination, and the camera model."""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pygeomag import GeoMag

from pbvs_companion.model.attitude_paper import paper_angles, paper_attitude
from pbvs_companion.model.camera import Intrinsics, normalize_pixel, project_point
from pbvs_companion.model.declination import decimal_year, declination_rad, magnetic_field_ned_ut, true_azimuth_rad
from pbvs_companion.model.rotation import camera_angles, camera_to_ned, wrap_pi

FIELD_NED_UT = np.array([35.77, -3.10, 29.95])  # WMM at the paper's landmark, 2026
G = 9.80665


@settings(max_examples=300, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(0.02, 1.5), st.floats(-math.pi, math.pi))
def test_paper_attitude_at_rest_recovers_roll_tilt_and_magnetic_azimuth(roll, tilt, azimuth):
    R_nc = camera_to_ned(roll, tilt, azimuth)
    accel = R_nc.T @ np.array([0.0, 0.0, -G])  # specific force at rest
    mag = R_nc.T @ FIELD_NED_UT
    r, t, a = paper_attitude(accel, mag)
    magnetic_north = math.atan2(FIELD_NED_UT[1], FIELD_NED_UT[0])
    assert t == pytest.approx(tilt, abs=1e-9)
    assert r == pytest.approx(roll, abs=1e-9)
    assert wrap_pi(a - (azimuth - magnetic_north)) == pytest.approx(0.0, abs=1e-9)


def test_eq9_roll_uses_atan2_not_the_printed_tan():
    gravity = np.array(
        [G * math.sin(0.3) * math.cos(0.5), -G * math.sin(0.5), G * math.cos(0.3) * math.cos(0.5)]
    )  # Eq. 8
    theta, phi, _ = paper_angles(gravity, np.array([1.0, 0.0, 0.5]))
    assert phi == pytest.approx(0.3)
    assert theta == pytest.approx(0.5)
    assert math.tan(gravity[0] / gravity[2]) != pytest.approx(0.3, abs=1e-3)  # the typo would be wrong


def test_paper_mode_is_fooled_by_acceleration():
    """1 m/s^2 of horizontal acceleration tilts the static solution by atan(1/9.81) = 5.8 deg."""
    R_nc = camera_to_ned(0.0, math.radians(60.0), 0.0)
    accel = R_nc.T @ (np.array([1.0, 0.0, 0.0]) - np.array([0.0, 0.0, G]))
    _, tilt, _ = paper_attitude(accel, R_nc.T @ FIELD_NED_UT)
    assert abs(math.degrees(tilt) - 60.0) == pytest.approx(math.degrees(math.atan(1.0 / G)), abs=0.05)


@pytest.mark.parametrize(
    ("lat", "lon", "date"),
    [
        (26.054807, 119.198058, dt.date(2026, 12, 14)),
        (-33.86, 151.21, dt.date(2025, 6, 1)),
        (64.1, -21.9, dt.date(2027, 3, 3)),
    ],
)
def test_declination_matches_pygeomag(lat, lon, date):
    expected = GeoMag().calculate(glat=lat, glon=lon, alt=0.0, time=decimal_year(date))
    assert math.degrees(declination_rad(lat, lon, date)) == pytest.approx(expected.d, abs=1e-3)
    north, east, down = magnetic_field_ned_ut(lat, lon, date)
    assert (north, east, down) == pytest.approx((expected.x / 1e3, expected.y / 1e3, expected.z / 1e3), rel=1e-4)


def test_paper_landmark_declination_is_about_minus_4p9_deg():
    d = math.degrees(declination_rad(26.054807, 119.198058, dt.date(2026, 1, 1)))
    assert d == pytest.approx(-4.9, abs=0.15)
    # A magnetic azimuth of 90 deg is a true azimuth of about 85.1 deg there.
    assert math.degrees(true_azimuth_rad(math.radians(90.0), math.radians(d))) == pytest.approx(90.0 + d)


@settings(max_examples=200, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.4, 0.4))
def test_project_then_normalize_round_trips_through_distortion(x, y):
    intr = Intrinsics(1400.0, 1400.0, 960.0, 540.0, distortion=(-0.15, 0.04, 0.001, -0.001, 0.0))
    u, v = project_point(np.array([x, y, 1.0]), intr)
    xn, yn = normalize_pixel(u, v, intr)
    assert (xn, yn) == pytest.approx((x, y), abs=1e-9)


def test_camera_angles_invert_camera_to_ned():
    for roll, tilt, az in [(0.1, 0.7, 2.5), (-0.3, 1.2, -1.0), (0.0, 0.3, 0.0)]:
        assert camera_angles(camera_to_ned(roll, tilt, az)) == pytest.approx((roll, tilt, az), abs=1e-12)

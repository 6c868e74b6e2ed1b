"""Round trips: put a UAV somewhere, point the camera at the landmark exactly, solve, get the UAV back."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geographiclib.geodesic import Geodesic
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pbvs_companion.model.camera import Intrinsics, project_point
from pbvs_companion.model.geodesy import landmark_to_uav
from pbvs_companion.model.locate import locate
from pbvs_companion.model.rotation import body_to_ned, camera_to_ned

WGS84 = Geodesic.WGS84

latitudes = st.floats(min_value=-80.0, max_value=80.0)
longitudes = st.floats(min_value=-180.0, max_value=180.0)
ranges = st.floats(min_value=0.0, max_value=500.0)
heights = st.floats(min_value=1.0, max_value=300.0)
bearings = st.floats(min_value=0.0, max_value=360.0, exclude_max=True)


def _place_uav(lat, lon, bearing_deg, range_m):
    """Truth: the UAV at ``range_m`` along the geodesic leaving the landmark at ``bearing_deg``."""
    out = WGS84.Direct(lat, lon, bearing_deg, range_m)
    # The camera at the UAV looks back along the geodesic: the reverse of the forward azimuth there.
    look_deg = out["azi2"] + 180.0
    return out["lat2"], out["lon2"], look_deg


def _distance_m(lat1, lon1, lat2, lon2):
    return WGS84.Inverse(lat1, lon1, lat2, lon2)["s12"]


@settings(max_examples=300, deadline=None)
@given(latitudes, longitudes, ranges, heights, bearings)
def test_wgs84_round_trip_recovers_uav_within_1mm(lat, lon, range_m, height_m, bearing_deg):
    uav_lat, uav_lon, look_deg = _place_uav(lat, lon, bearing_deg, range_m)
    tilt = math.atan2(range_m, height_m)
    fix = locate(lat, lon, 12.0, height_m, tilt, math.radians(look_deg), model="wgs84")
    assert _distance_m(fix.lat_deg, fix.lon_deg, uav_lat, uav_lon) < 1e-3
    assert fix.alt_m == pytest.approx(12.0 + height_m, abs=1e-9)
    assert fix.ground_range_m == pytest.approx(range_m, abs=1e-6)


@settings(max_examples=300, deadline=None)
@given(latitudes, longitudes, ranges, heights, bearings)
def test_spherical_round_trip_within_0p7_percent_of_range(lat, lon, range_m, height_m, bearing_deg):
    uav_lat, uav_lon, look_deg = _place_uav(lat, lon, bearing_deg, range_m)
    tilt = math.atan2(range_m, height_m)
    fix = locate(lat, lon, 0.0, height_m, tilt, math.radians(look_deg), model="spherical")
    assert _distance_m(fix.lat_deg, fix.lon_deg, uav_lat, uav_lon) <= 0.007 * range_m + 1e-6


def test_camera_azimuth_is_reversed_for_the_landmark_azimuth():
    """A UAV south of the landmark looks north (azimuth 0): the paper's A_AZ = psi would put it north."""
    fix = locate(26.054807, 119.198058, 10.0, 5.0, math.radians(60.0), 0.0)
    assert fix.lat_deg < 26.054807
    assert fix.north_m == pytest.approx(-5.0 * math.tan(math.radians(60.0)), abs=1e-6)
    assert abs(fix.east_m) < 1e-6
    assert math.degrees(fix.bearing_from_landmark_rad) % 360.0 == pytest.approx(180.0, abs=1e-6)


def test_spherical_longitude_does_not_fold_past_90_degrees_of_azimuth():
    """Eq. 3's bare arcsin would mirror a UAV south-east of the landmark to the north-east."""
    lat, lon, _ = landmark_to_uav(10.0, 20.0, 1000.0, math.radians(315.0), model="spherical")  # looks NW: UAV is SE
    assert lat < 10.0
    assert lon > 20.0


# --- off-axis pixels, roll, lever arm -----------------------------------------------------------------


def _local_truth_pixel(uav_ne_d, lever_b, R_nb, roll, tilt, azimuth, intrinsics):
    """Project the landmark (origin) into a camera on a UAV at local NED ``uav_ne_d``."""
    camera = np.asarray(uav_ne_d) + R_nb @ np.asarray(lever_b)
    R_nc = camera_to_ned(roll, tilt, azimuth)
    p_cam = R_nc.T @ (np.zeros(3) - camera)
    return project_point(p_cam, intrinsics), camera


@settings(max_examples=200, deadline=None)
@given(
    north=st.floats(-30.0, 30.0),
    east=st.floats(-30.0, 30.0),
    height=st.floats(2.0, 60.0),
    roll=st.floats(-0.3, 0.3),
    d_tilt=st.floats(-0.15, 0.15),
    d_az=st.floats(-0.15, 0.15),
    body_roll=st.floats(-0.3, 0.3),
    body_pitch=st.floats(-0.3, 0.3),
    body_yaw=st.floats(-math.pi, math.pi),
    distorted=st.booleans(),
)
def test_off_axis_pixel_with_roll_and_lever_arm_round_trip(
    north, east, height, roll, d_tilt, d_az, body_roll, body_pitch, body_yaw, distorted
):
    intrinsics = Intrinsics(
        1400.0, 1410.0, 960.0, 540.0, distortion=(-0.12, 0.03, 0.001, -0.0005, 0.0) if distorted else (0.0,) * 5
    )
    lever = (0.12, -0.03, 0.08)
    R_nb = body_to_ned(body_roll, body_pitch, body_yaw)
    camera = np.array([north, east, -height]) + R_nb @ np.array(lever)
    # Point roughly at the landmark, then miss it by (d_tilt, d_az): the pixel carries the residual.
    rng_h = math.hypot(camera[0], camera[1])
    tilt = max(0.0, math.atan2(rng_h, -camera[2]) + d_tilt)
    azimuth = math.atan2(-camera[1], -camera[0]) + d_az
    assume(tilt < math.radians(85.0))
    (u, v), _ = _local_truth_pixel((north, east, -height), lever, R_nb, roll, tilt, azimuth, intrinsics)
    assume(0.0 <= u <= 1920.0 and 0.0 <= v <= 1080.0)  # the camera can only see what is on the sensor
    fix = locate(
        0.0,
        0.0,
        0.0,
        -float(camera[2]),
        tilt,
        azimuth,
        roll_rad=roll,
        pixel_px=(u, v),
        intrinsics=intrinsics,
        lever_arm_body_m=lever,
        R_nb=R_nb,
    )
    assert fix.north_m == pytest.approx(north, abs=2e-4)
    assert fix.east_m == pytest.approx(east, abs=2e-4)
    assert fix.alt_m == pytest.approx(height, abs=1e-6)


def test_ignoring_the_pixel_residual_costs_metres():
    """The paper's assumption 3 (landmark on the axis) versus the exact solve, for a 100 px miss."""
    intrinsics = Intrinsics(2058.9, 2058.9, 959.5, 539.5)
    exact = locate(0.0, 0.0, 0.0, 5.0, math.radians(70.0), 0.0, pixel_px=(959.5, 639.5), intrinsics=intrinsics)
    on_axis = locate(0.0, 0.0, 0.0, 5.0, math.radians(70.0), 0.0)
    assert abs(exact.north_m - on_axis.north_m) > 1.0

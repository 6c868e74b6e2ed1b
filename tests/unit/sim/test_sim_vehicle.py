"""Vehicle truth: limits, hovers, determinism, multirotor tilt, body rates, gusts, orbit, geodesy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbvs_companion.model.atmosphere import GRAVITY_M_S2
from pbvs_companion.model.geodesy import local_ne_m
from pbvs_companion.model.rotation import body_to_ned
from pbvs_companion.sim.scenario import Scenario, load_scenario, parse_scenario
from pbvs_companion.sim.vehicle import VehicleTruth, euler_rates_to_body, plan_route, trapezoid_duration_s

CALM = {"disturbance": {"shake_amplitude_deg": 0.0, "gust_accel_rms_m_s2": 0.0}}


@pytest.fixture(scope="module")
def calm() -> VehicleTruth:
    return VehicleTruth(parse_scenario(CALM))


@pytest.fixture(scope="module")
def field() -> VehicleTruth:
    return VehicleTruth(load_scenario("paper-field"))


def test_trapezoid_duration():
    # 12 m at 2 m/s and 1.5 m/s^2: 4/3 s up, 4/3 s down, 12 - 8/3 m at 2 m/s.
    assert trapezoid_duration_s(12.0, 2.0, 1.5) == pytest.approx(8.0 / 3.0 + (12.0 - 8.0 / 3.0) / 2.0)
    # Too short to reach the speed: a triangle.
    assert trapezoid_duration_s(1.0, 2.0, 1.0) == pytest.approx(2.0)
    assert trapezoid_duration_s(0.0, 2.0, 1.0) == 0.0


def test_paper_field_route_fits_in_90_s():
    legs = plan_route(Scenario().route)
    assert [leg.kind for leg in legs] == ["hold", "line", "hold", "line", "hold", "line", "hold"]
    assert legs[-1].t0_s < 90.0
    assert legs[2].t1_s - legs[2].t0_s == 10.0


def test_route_respects_speed_and_acceleration_limits(calm):
    speed = np.linalg.norm(calm._grid[:, 3:6], axis=1)
    accel = np.linalg.norm(calm._grid[:, 6:9], axis=1)
    assert speed.max() <= 2.0 + 1e-9
    assert speed.max() > 1.99  # it does fly at the limit
    assert accel.max() <= 1.5 + 1e-9
    assert accel.max() > 1.4
    # The smoothing makes the acceleration continuous: bounded jerk.
    jerk = np.linalg.norm(np.diff(calm._grid[:, 6:9], axis=0), axis=1) * calm.rate_hz
    assert jerk.max() < 3.0 * 1.5 / 0.4 + 1.0


def test_hovers_hold_the_waypoints(calm):
    half_window = 0.2 + 0.01
    for leg in plan_route(calm.scenario.route)[:-1]:
        if leg.kind != "hold":
            continue
        t = np.linspace(leg.t0_s + half_window, leg.t1_s - half_window, 50)
        s = calm.sample(t)
        np.testing.assert_allclose(s.position_ned_m, np.tile(leg.start_ned_m, (t.size, 1)), atol=1e-9)
        np.testing.assert_allclose(s.velocity_ned_m_s, 0.0, atol=1e-9)
        # Hovering in still air is level (the face-landmark yaw is constant).
        np.testing.assert_allclose(s.euler_rad[:, :2], 0.0, atol=1e-9)


def test_yaw_faces_the_landmark_while_hovering(calm):
    state = calm.state(10.0)
    north, east, _ = state.position_ned_m
    assert state.yaw_rad == pytest.approx(math.atan2(-east, -north), abs=1e-6)
    forward = state.R_nb @ np.array([1.0, 0.0, 0.0])
    to_landmark = -np.array([north, east]) / math.hypot(north, east)
    assert forward[:2] @ to_landmark == pytest.approx(1.0, abs=1e-6)


def test_tilt_follows_the_acceleration_like_a_multirotor(calm):
    t = np.linspace(20.0, 70.0, 400)
    s = calm.sample(t)
    thrust_dir = -s.R_nb[:, :, 2]  # thrust is along body -z
    expected = s.accel_ned_m_s2 - np.array([0.0, 0.0, GRAVITY_M_S2])
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(thrust_dir, expected, atol=1e-5)  # to the grid's interpolation
    # Accelerating north at yaw 0 would pitch the nose down; here: the biggest tilt is atan(1.5 / g).
    tilt = np.arccos(np.clip(-thrust_dir[:, 2], -1.0, 1.0))
    assert tilt.max() == pytest.approx(math.atan(1.5 / GRAVITY_M_S2), abs=0.01)


def test_nose_down_when_accelerating_forward():
    scenario = parse_scenario(
        {
            **CALM,
            "route": {
                "start_north_m": -10.0,
                "start_east_m": 0.0,
                "start_hover_s": 1.0,
                "yaw_mode": "fixed",
                "yaw_deg": 0.0,
                "waypoints": [{"north_m": 10.0, "east_m": 0.0, "height_m": 5.0}],
            },
            "duration_s": 15.0,
        }
    )
    state = VehicleTruth(scenario).state(1.0 + 0.6)  # accelerating north
    assert state.accel_ned_m_s2[0] > 1.0
    assert state.pitch_rad < -0.1
    assert abs(state.roll_rad) < 1e-9


def test_body_rates_match_the_rotation_derivative(field):
    h = 1e-4
    for t in (5.0, 23.3, 44.4, 61.0):
        s0, s1, s2 = (field.sample([t + dt]) for dt in (-h, 0.0, h))
        dR = (s2.R_nb[0] - s0.R_nb[0]) / (2.0 * h)
        omega = s1.R_nb[0].T @ dR  # skew(omega_body)
        numeric = np.array([omega[2, 1], omega[0, 2], omega[1, 0]])
        np.testing.assert_allclose(s1.body_rate_rad_s[0], numeric, atol=2e-3)
    assert euler_rates_to_body(np.zeros((1, 3)), np.array([[1.0, 2.0, 3.0]])).tolist() == [[1.0, 2.0, 3.0]]


def test_shake_and_gusts_are_as_asked(field, calm):
    t = np.arange(1.0, 19.0, 0.01)  # the start hover: only the disturbances move it
    s, c = field.sample(t), calm.sample(t)
    # ±2 deg amplitude: RMS 2/sqrt(2) deg per axis.
    shake_rms_deg = np.degrees(np.sqrt(np.mean(field.shake(np.arange(0.0, 90.0, 0.01)) ** 2, axis=0)))
    assert shake_rms_deg == pytest.approx([math.sqrt(2.0)] * 3, rel=0.1)
    # Yaw carries the shake alone; roll and pitch carry it plus the lean against the gusts.
    np.testing.assert_allclose(s.euler_rad[:, 2] - c.euler_rad[:, 2], field.shake(t)[:, 2], atol=1e-6)
    deviation = s.position_ned_m - c.position_ned_m
    dev_rms = np.sqrt(np.mean(deviation[:, :2] ** 2))
    assert 0.005 < dev_rms < 0.5  # a disturbance around the route, not a drift
    assert np.max(np.abs(deviation)) < 1.5
    gust_rms = np.sqrt(np.mean(np.sum(field.gust(np.arange(0.0, 90.0, 0.01))[:, :2] ** 2, axis=1)))
    assert gust_rms == pytest.approx(0.5, rel=0.1)


def test_leans_into_slow_wind():
    scenario = parse_scenario(
        {
            "duration_s": 60.0,
            "route": {"start_hover_s": 60.0, "waypoints": []},
            "disturbance": {"shake_amplitude_deg": 0.0, "gust_band_hz": [0.01, 0.05]},
        }
    )
    truth = VehicleTruth(scenario)
    t = np.arange(0.0, 60.0, 0.05)
    s = truth.sample(t)
    gust = truth.gust(t)
    # Below the position loop's bandwidth the controller cancels the push: thrust = -gust, the
    # vehicle tilts toward where the wind comes from.
    tilt_north = -s.R_nb[:, 0, 2] * GRAVITY_M_S2  # horizontal thrust, north
    assert np.corrcoef(tilt_north, gust[:, 0])[0, 1] < -0.9


def test_deterministic_by_seed():
    scenario = parse_scenario({"duration_s": 10.0})
    a, b = VehicleTruth(scenario), VehicleTruth(scenario)
    c = VehicleTruth(scenario, seed=2)
    np.testing.assert_array_equal(a._grid, b._grid)
    assert not np.allclose(a._grid, c._grid)
    assert a.state(3.3).position_ned_m == b.state(3.3).position_ned_m


def test_state_matches_sample_and_geodesy(field):
    state = field.state(33.3)
    s = field.sample([33.3])
    np.testing.assert_allclose(state.position_ned_m, s.position_ned_m[0])
    np.testing.assert_allclose(state.R_nb, s.R_nb[0], atol=1e-12)
    np.testing.assert_allclose(state.R_nb, body_to_ned(state.roll_rad, state.pitch_rad, state.yaw_rad))
    origin = field.scenario.origin
    north, east = local_ne_m(origin.lat_deg, origin.lon_deg, state.lat_deg, state.lon_deg)
    assert (north, east) == pytest.approx(state.position_ned_m[:2], abs=1e-6)
    assert state.alt_m == pytest.approx(origin.alt_m + state.height_m)
    assert math.isnan(field.state(33.3, geodetic=False).lat_deg)
    lat, lon = field.geodetic([state.position_ned_m[0]], [state.position_ned_m[1]])
    assert (lat[0], lon[0]) == pytest.approx((state.lat_deg, state.lon_deg))


def test_orbit_flies_the_circle():
    scenario = parse_scenario({**load_scenario("orbit").model_dump(), **CALM})
    truth = VehicleTruth(scenario)
    t = np.arange(20.0, 110.0, 0.1)
    s = truth.sample(t)
    radius = np.hypot(s.position_ned_m[:, 0], s.position_ned_m[:, 1])
    # The route's smoothing window pulls an arc in by r (w sigma)^2 / 2: under a millimetre here.
    np.testing.assert_allclose(radius, 15.0, atol=2e-3)
    np.testing.assert_allclose(np.linalg.norm(s.velocity_ned_m_s, axis=1), 2.0, atol=2e-4)
    np.testing.assert_allclose(-s.position_ned_m[:, 2], 8.0, atol=1e-9)
    # Clockwise from above: the bearing from the centre increases.
    bearing = np.unwrap(np.arctan2(s.position_ned_m[:, 1], s.position_ned_m[:, 0]))
    assert np.all(np.diff(bearing) > 0.0)
    assert bearing[-1] - bearing[0] == pytest.approx((t[-1] - t[0]) * 2.0 / 15.0, rel=1e-4)
    assert np.linalg.norm(truth._grid[:, 6:9], axis=1).max() <= 1.5 + 1e-9

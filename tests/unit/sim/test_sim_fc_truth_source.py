"""FcTruthSource: SIMSTATE/SIM_STATE/HIL_STATE_QUATERNION in, interpolated vehicle truth out (pure; no sockets)."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.estimation import quaternion
from pbvs_companion.fc.codec import MavCodec, mavlink2
from pbvs_companion.fc.link import Autopilot
from pbvs_companion.model.atmosphere import GRAVITY_M_S2
from pbvs_companion.model.geodesy import offset_ne_to_geodetic
from pbvs_companion.model.rotation import body_to_ned
from pbvs_companion.sim.fc_truth import EXTRAPOLATE_MAX_S, FcTruthFeed, FcTruthSource
from pbvs_companion.sim.scenario import load_scenario

NS = 1_000_000_000
SCENARIO = load_scenario("paper-field")
REF = SCENARIO.origin
T0 = 5 * NS


def _simstate(north_m, east_m, roll=0.0, pitch=0.0, yaw=0.0, gyro=(0.0, 0.0, 0.0), force=(0.0, 0.0, -GRAVITY_M_S2)):
    lat, lon = offset_ne_to_geodetic(REF.lat_deg, REF.lon_deg, north_m, east_m)
    return mavlink2.MAVLink_simstate_message(
        roll, pitch, yaw, *force, *gyro, round(lat * 1e7), round(lon * 1e7)
    )  # fmt: skip


def _sim_state(north_m, east_m, alt_m, yaw=0.0, vel=(0.0, 0.0, 0.0)):
    lat, lon = offset_ne_to_geodetic(REF.lat_deg, REF.lon_deg, north_m, east_m)
    return mavlink2.MAVLink_sim_state_message(
        1.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw, 0.0, 0.0, -GRAVITY_M_S2, 0.0, 0.0, 0.0,
        lat, lon, alt_m, 0.0, 0.0, *vel, round(lat * 1e7), round(lon * 1e7),
    )  # fmt: skip


def _hil_state(t_us, north_m, east_m, alt_m, euler=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)):
    """PX4's HIL_STATE_QUATERNION as SIH fills it; xacc..zacc carry PX4's whole-m/s² NED values (ignored)."""
    lat, lon = offset_ne_to_geodetic(REF.lat_deg, REF.lon_deg, north_m, east_m)
    q = quaternion.from_matrix(body_to_ned(*euler))
    return mavlink2.MAVLink_hil_state_quaternion_message(
        t_us, [float(v) for v in q], *rates, round(lat * 1e7), round(lon * 1e7), round(alt_m * 1000),
        *(round(v * 100) for v in vel), 0, 0, 99, -99, 99,
    )  # fmt: skip


def _gpi(alt_m):
    return mavlink2.MAVLink_global_position_int_message(0, 1, 1, round(alt_m * 1000), 0, 0, 0, 0, 0)


def test_before_any_sample_the_vehicle_stands_at_the_route_start_above_the_ground():
    src = FcTruthSource(SCENARIO, T0)
    s = src.state(1.0)
    assert s.position_ned_m[0] == pytest.approx(SCENARIO.route.start_north_m)
    assert s.position_ned_m[1] == pytest.approx(SCENARIO.route.start_east_m)
    assert -s.position_ned_m[2] == pytest.approx(src.min_height_m)  # camera kept above the ground plane
    assert s.accel_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0))


def test_interpolates_between_samples_and_uses_the_global_position_altitude():
    src = FcTruthSource(SCENARIO, T0)
    src.observe(_gpi(REF.alt_m + 5.0), T0)
    src.observe(_gpi(REF.alt_m + 7.0), T0 + NS)
    assert src.observe(_simstate(-4.0, 2.0, yaw=0.2), T0)
    assert src.observe(_simstate(-2.0, 4.0, yaw=0.4), T0 + NS)
    s = src.state(0.25)
    assert s.position_ned_m[0] == pytest.approx(-3.5, abs=0.02)
    assert s.position_ned_m[1] == pytest.approx(2.5, abs=0.02)
    assert s.height_m == pytest.approx(5.5, abs=0.02)
    assert s.yaw_rad == pytest.approx(0.25)
    assert s.velocity_ned_m_s == pytest.approx((2.0, 2.0, -2.0), abs=0.02)
    assert src.altitude_source() == "global_position_int"
    assert s.lat_deg == pytest.approx(offset_ne_to_geodetic(REF.lat_deg, REF.lon_deg, -3.5, 2.5)[0], abs=1e-7)


def test_extrapolation_is_capped_then_held():
    src = FcTruthSource(SCENARIO, T0)
    src.observe(_simstate(0.0, 0.0), T0)
    src.observe(_simstate(1.0, 0.0), T0 + NS)  # 1 m/s north
    near = src.state(1.05).position_ned_m[0]
    far = src.state(5.0).position_ned_m[0]
    assert near == pytest.approx(1.05, abs=0.02)
    assert far == pytest.approx(1.0 + EXTRAPOLATE_MAX_S, abs=0.02)


def test_yaw_is_unwrapped_across_pi():
    src = FcTruthSource(SCENARIO, T0)
    src.observe(_simstate(0.0, 0.0, yaw=math.pi - 0.1), T0)
    src.observe(_simstate(0.0, 0.0, yaw=-math.pi + 0.1), T0 + NS)
    mid = src.state(0.5).yaw_rad
    assert abs(abs(mid) - math.pi) < 1e-6  # through pi, not through 0


def test_sim_state_gives_the_altitude_and_is_the_pose_only_without_simstate():
    src = FcTruthSource(SCENARIO, T0)
    src.observe(_gpi(REF.alt_m + 50.0), T0)  # the EKF's altitude loses to SIM_STATE's
    src.observe(_sim_state(3.0, 0.0, REF.alt_m + 6.0), T0)
    src.observe(_sim_state(3.0, 0.0, REF.alt_m + 6.0), T0 + NS)
    assert src.state(0.5).height_m == pytest.approx(6.0, abs=0.02)
    assert src.state(0.5).position_ned_m[0] == pytest.approx(3.0, abs=0.02)
    assert src.altitude_source() == "sim_state"
    # Once SIMSTATE arrives it is the pose; SIM_STATE then only adds altitude.
    src.observe(_simstate(8.0, 0.0), T0 + 2 * NS)
    src.observe(_sim_state(99.0, 0.0, REF.alt_m + 6.0), T0 + 2 * NS + NS // 10)
    assert src.state(2.1).position_ned_m[0] == pytest.approx(8.0, abs=0.6)
    assert src.counts == {"SIMSTATE": 1, "SIM_STATE": 3, "HIL_STATE_QUATERNION": 0, "GLOBAL_POSITION_INT": 1}


def test_garbage_and_positionless_samples_are_counted_and_dropped():
    src = FcTruthSource(SCENARIO, T0)
    assert not src.observe(mavlink2.MAVLink_simstate_message(0, 0, 0, 0, 0, -9.8, 0, 0, 0, 0, 0), T0)
    assert not src.observe(_simstate(0.0, 0.0, roll=math.nan), T0)
    src.observe(_simstate(1.0, 1.0), T0 + NS)
    assert not src.observe(_simstate(2.0, 2.0), T0)  # out of order
    assert src.rejected == 3
    assert src.has_samples


@settings(max_examples=40, deadline=None)
@given(
    roll=st.floats(-0.5, 0.5),
    pitch=st.floats(-0.5, 0.5),
    yaw=st.floats(-3.1, 3.1),
    accel=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)),
)
def test_kinematic_acceleration_from_the_specific_force(roll, pitch, yaw, accel):
    """SIMSTATE's accelerometer reading f = R^T (a - g) gives back a = R f + g."""
    R = body_to_ned(roll, pitch, yaw)
    force = R.T @ (np.asarray(accel) - np.array([0.0, 0.0, GRAVITY_M_S2]))
    src = FcTruthSource(SCENARIO, T0)
    src.observe(_simstate(0.0, 0.0, roll, pitch, yaw, force=tuple(force)), T0)
    s = src.state(0.0)
    assert s.accel_ned_m_s2 == pytest.approx(accel, abs=1e-6)
    assert np.allclose(s.R_nb, R)


def test_sample_matches_state():
    src = FcTruthSource(SCENARIO, T0)
    src.observe(_gpi(REF.alt_m + 5.0), T0)
    for k in range(5):
        src.observe(_simstate(k * 0.5, -k * 0.2, yaw=0.1 * k), T0 + k * NS // 4)
    t = np.array([0.1, 0.3, 0.7])
    samples = src.sample(t)
    for i, ti in enumerate(t):
        assert samples.position_ned_m[i] == pytest.approx(src.state(float(ti)).position_ned_m)
    assert samples.R_nb.shape == (3, 3, 3)


def test_px4_sih_hil_state_quaternion_as_recorded_gives_a_level_vehicle_at_rest():
    """A message recorded from PX4 main's SIH at rest (its quaternion is -1: the same rotation as +1)."""
    raw = mavlink2.MAVLink_hil_state_quaternion_message(
        3276000, [-1.0, 0.0, 6.402842700481415e-09, 2.7939677238464355e-09], 0.0, 0.0, 0.0,
        473977432, 85455942, 489399, 0, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip
    sender, receiver = MavCodec(1, 1), MavCodec(255, 190)
    (msg,) = receiver.feed(sender.encode(raw))
    src = FcTruthSource(SCENARIO, T0)
    assert src.observe(msg, T0)
    s = src.state(0.0)
    assert (s.roll_rad, s.pitch_rad, s.yaw_rad) == pytest.approx((0.0, 0.0, 0.0), abs=1e-7)
    assert s.alt_m == pytest.approx(489.399)
    assert s.accel_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert src.altitude_source() == "hil_state_quaternion"
    assert src.counts["HIL_STATE_QUATERNION"] == 1
    assert src.report()["hil_state_quaternion"] == 1


@settings(max_examples=30, deadline=None)
@given(
    euler=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-3.1, 3.1)),
    accel=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-2, 2)),
)
def test_px4_hil_state_quaternion_pose_attitude_and_acceleration(euler, accel):
    """Attitude back from the quaternion; the acceleration from the velocity over FC time, not xacc."""
    src = FcTruthSource(SCENARIO, T0)
    a = np.asarray(accel)
    for k in range(20):  # 25 Hz for 0.8 s, from rest at (-6, 3) 5 m up
        t_s = k * 0.04
        ne = np.array([-6.0, 3.0]) + 0.5 * a[:2] * t_s**2
        assert src.observe(
            _hil_state(10_000_000 + k * 40_000, ne[0], ne[1], REF.alt_m + 5.0 - 0.5 * a[2] * t_s**2, euler, a * t_s),
            T0 + k * NS // 25,
        )
    s = src.state(0.7)
    assert (s.roll_rad, s.pitch_rad) == pytest.approx(euler[:2], abs=1e-6)
    assert math.remainder(s.yaw_rad - euler[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
    assert s.accel_ned_m_s2 == pytest.approx(accel, abs=0.15)  # cm/s velocity over 0.1-0.14 s
    assert s.position_ned_m[0] == pytest.approx(-6.0 + 0.5 * a[0] * 0.49, abs=0.02)
    assert s.height_m == pytest.approx(5.0 - 0.5 * a[2] * 0.49, abs=0.02)


def test_simstate_is_the_pose_while_present_and_hil_state_quaternion_only_without_it():
    src = FcTruthSource(SCENARIO, T0)
    assert src.observe(_hil_state(1_000_000, 2.0, 0.0, REF.alt_m + 4.0), T0)
    assert src.observe(_hil_state(2_000_000, 2.0, 0.0, REF.alt_m + 4.0), T0 + NS)
    assert src.state(0.5).position_ned_m[0] == pytest.approx(2.0, abs=0.01)
    src.observe(_simstate(8.0, 0.0), T0 + 2 * NS)
    src.observe(_hil_state(3_000_000, 99.0, 0.0, REF.alt_m + 4.0), T0 + 2 * NS + NS // 10)
    assert src.state(2.1).position_ned_m[0] == pytest.approx(8.0, abs=0.6)  # SIMSTATE, extrapolated; not 99
    assert src.state(2.1).height_m == pytest.approx(4.0, abs=0.01)  # its altitude is still used


def test_hil_state_quaternion_without_a_valid_quaternion_is_counted_and_dropped():
    src = FcTruthSource(SCENARIO, T0)
    bad = _hil_state(1_000_000, 1.0, 1.0, REF.alt_m)
    bad.attitude_quaternion = [0.0, 0.0, 0.0, 0.0]
    assert not src.observe(bad, T0)
    bad.attitude_quaternion = [math.nan, 0.0, 0.0, 1.0]
    assert not src.observe(bad, T0)
    assert src.rejected == 2
    assert not src.has_samples


@pytest.mark.parametrize(
    ("autopilot", "expected"),
    [
        (Autopilot.PX4, {mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION}),
        (Autopilot.ARDUPILOT, {mavlink2.MAVLINK_MSG_ID_SIMSTATE, mavlink2.MAVLINK_MSG_ID_SIM_STATE}),
        (
            Autopilot.UNKNOWN,
            {
                mavlink2.MAVLINK_MSG_ID_SIMSTATE,
                mavlink2.MAVLINK_MSG_ID_SIM_STATE,
                mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
            },
        ),
    ],
)
def test_the_feed_asks_each_autopilot_for_its_own_truth_streams(autopilot, expected):
    """ArduPilot answers a request for a stream it lacks with a STATUSTEXT the pilot sees."""
    link = types.SimpleNamespace(autopilot=autopilot)
    assert set(FcTruthFeed(FcTruthSource(SCENARIO, T0), link)._stream_ids()) == expected


def test_hil_state_quaternion_bursts_keep_the_fcs_spacing_and_do_not_jump():
    """Samples 40 ms apart at the FC that arrive in bursts (a busy host) keep their FC spacing."""
    src = FcTruthSource(SCENARIO, T0)
    arrivals = []
    for k in range(12):  # hovering, drifting 1 cm per sample east; every third arrives 1 ms after the one before
        arrival = T0 + (k // 3) * 120_000_000 + (k % 3) * 1_000_000 + 80_000_000
        arrivals.append(arrival)
        assert src.observe(_hil_state(10_000_000 + k * 40_000, -6.0, 3.0 + 0.01 * k, REF.alt_m + 5.0), arrival)
    gaps = np.diff(src._pose_t)
    # the FC's spacing, not the arrivals', once the first burst has shown the least delay
    assert np.allclose(gaps[2:], 40_000_000)
    assert (gaps > 0).all()
    assert src._pose_t[-1] <= arrivals[-1]
    for t_s in np.linspace(0.0, 0.6, 61):  # on the drift everywhere, also extrapolated (capped)
        east = src.state(float(t_s), geodetic=False).position_ned_m[1]
        assert 2.99 <= east <= 3.11 + 0.25 * EXTRAPOLATE_MAX_S + 0.005, (t_s, east)
        if t_s >= 0.2:  # past the first burst; the drift is 0.25 m/s
            assert abs(src.state(float(t_s), geodetic=False).velocity_ned_m_s[1]) < 0.5


def test_samples_arriving_together_give_no_huge_rate_or_extrapolation():
    """SIMSTATE carries no FC time: two arriving 1 ms apart must not make a rate of metres a second."""
    src = FcTruthSource(SCENARIO, T0)
    src.observe(_simstate(-6.0, 3.00), T0)
    src.observe(_simstate(-6.0, 3.02), T0 + 100_000_000)
    src.observe(_simstate(-6.0, 3.04), T0 + 101_000_000)  # a burst
    s = src.state(0.101 + EXTRAPOLATE_MAX_S, geodetic=False)
    assert abs(s.velocity_ned_m_s[1]) < 1.0
    assert s.position_ned_m[1] == pytest.approx(3.04, abs=0.05)

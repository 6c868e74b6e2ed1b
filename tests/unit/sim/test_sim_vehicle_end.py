"""Vehicle truth past the end of its grid (duration_s + 2 s): a hover at the last pose."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.sim.scenario import load_scenario, parse_scenario
from pbvs_companion.sim.vehicle import VehicleTruth


@pytest.fixture(scope="module")
def truth() -> VehicleTruth:
    # A short paper-field: the route is still flying (and shaking, gusting) when the grid ends.
    data = load_scenario("paper-field").model_dump()
    data["duration_s"] = 20.0
    return VehicleTruth(parse_scenario(data))


def _end_s(truth: VehicleTruth) -> float:
    return float(truth.t_grid_s[-1])


def test_the_grid_ends_moving(truth):
    # Otherwise the hover test below would prove nothing.
    last = truth.state(_end_s(truth), geodetic=False)
    assert np.linalg.norm(last.body_rate_rad_s) > 1e-3
    assert np.linalg.norm(last.velocity_ned_m_s) > 1e-2


@settings(max_examples=30, deadline=None)
@given(after_s=st.floats(min_value=1e-3, max_value=3600.0))
def test_past_the_end_the_pose_is_held_with_zero_rates_and_acceleration(truth, after_s):
    end = truth.state(_end_s(truth), geodetic=False)
    later = truth.state(_end_s(truth) + after_s)
    assert later.position_ned_m == pytest.approx(end.position_ned_m, abs=1e-9)
    assert (later.roll_rad, later.pitch_rad, later.yaw_rad) == pytest.approx(
        (end.roll_rad, end.pitch_rad, end.yaw_rad), abs=1e-12
    )
    np.testing.assert_allclose(later.R_nb, end.R_nb, atol=1e-12)
    assert later.body_rate_rad_s == (0.0, 0.0, 0.0)
    assert later.accel_ned_m_s2 == (0.0, 0.0, 0.0)
    assert later.velocity_ned_m_s == (0.0, 0.0, 0.0)
    assert np.isfinite(later.lat_deg)
    assert np.isfinite(later.lon_deg)


def test_sample_agrees_with_state_across_the_end(truth):
    end = _end_s(truth)
    t = np.array([end - 0.5, end - 1e-3, end, end + 1e-3, end + 10.0, end + 1000.0])
    samples = truth.sample(t)
    for k, t_s in enumerate(t):
        state = truth.state(float(t_s), geodetic=False)
        np.testing.assert_allclose(samples.position_ned_m[k], state.position_ned_m, atol=1e-9)
        np.testing.assert_allclose(samples.body_rate_rad_s[k], state.body_rate_rad_s, atol=1e-12)
        np.testing.assert_allclose(samples.accel_ned_m_s2[k], state.accel_ned_m_s2, atol=1e-12)
        np.testing.assert_allclose(samples.R_nb[k], state.R_nb, atol=1e-12)
    assert np.all(samples.body_rate_rad_s[3:] == 0.0)
    assert np.all(samples.velocity_ned_m_s[3:] == 0.0)
    # Before the end nothing changed: still the live grid.
    assert np.linalg.norm(samples.body_rate_rad_s[1]) > 0.0

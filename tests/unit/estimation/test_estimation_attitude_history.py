"""The attitude history: slerp between samples, nothing outside its span."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.estimation.attitude_history import AttitudeHistory, rotation_disagreement_rad
from pbvs_companion.model.rotation import camera_to_ned


def test_history_slerps_between_samples_and_refuses_outside() -> None:
    hist = AttitudeHistory(span_s=1.0)
    rate = math.radians(90.0)  # azimuth turning at 90 deg/s, sampled at 50 Hz
    for i in range(200):
        t_ns = i * 20_000_000
        hist.push(t_ns, camera_to_ned(0.0, 1.0, rate * t_ns * 1e-9), (0.01, 0.02, 0.03))
    newest = hist.newest_t_ns
    assert newest is not None
    # At least one second is kept.
    assert hist.oldest_t_ns is not None
    assert newest - hist.oldest_t_ns >= 1_000_000_000
    t_query = newest - 333_333_333  # between samples
    R = hist.rotation_at(t_query)
    assert R is not None
    assert rotation_disagreement_rad(R, camera_to_ned(0.0, 1.0, rate * t_query * 1e-9)) < math.radians(0.01)
    att = hist.attitude_at(t_query)
    assert att is not None
    assert att.sigma_azimuth_rad == pytest.approx(0.02)
    assert hist.rotation_at(newest - 1_100_000_000) is None  # expired
    assert hist.rotation_at(newest + 100_000_000) is None  # no far extrapolation
    before = len(hist)
    hist.push(newest - 5, np.eye(3), (0.0, 0.0, 0.0))  # out of order: ignored
    assert len(hist) == before


@settings(max_examples=25, deadline=None)
@given(
    st.floats(-math.pi, math.pi),
    st.floats(0.0, math.pi),
    st.floats(-math.pi, math.pi),
    st.lists(st.floats(-30.0, 30.0), min_size=3, max_size=3),
)
def test_the_vertical_specific_force_at_the_newest_sample_is_the_rotations_down_row(
    roll: float, tilt: float, azimuth: float, v: list[float]
) -> None:
    """The IMU path's shortcut (the down row alone, in floats) against the full rotation."""
    hist = AttitudeHistory(span_s=1.0)
    hist.push(5_000_000, camera_to_ned(0.0, 0.3, 0.2), (0.01, 0.02, 0.03))
    R = camera_to_ned(roll, tilt, azimuth)
    hist.push(10_000_000, R, (0.01, 0.02, 0.03))
    down = hist.raw_down_at(10_000_000, tuple(v))
    assert down is not None
    assert down == pytest.approx(float((R @ np.asarray(v))[2]), abs=1e-12)
    between = hist.raw_down_at(7_500_000, tuple(v))  # not the newest: through the slerp
    R_between = hist.raw_rotation_at(7_500_000)
    assert between is not None
    assert R_between is not None
    assert between == pytest.approx(float((R_between @ np.asarray(v))[2]), abs=1e-12)

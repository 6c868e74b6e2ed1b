"""Kinematic acceleration from the FC's velocity."""

from __future__ import annotations

import itertools
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.estimation.kinematic import VelocityDifferentiator

_NS = 1_000_000_000


@settings(max_examples=50, deadline=None)
@given(
    a=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-1, 1)),
    v0=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-1, 1)),
    rate_hz=st.sampled_from([5.0, 10.0, 50.0]),
)
def test_constant_acceleration_is_recovered(a, v0, rate_hz):
    diff = VelocityDifferentiator()
    out = None
    for k in range(int(3 * rate_hz)):
        t = k / rate_hz
        # Centimetre-per-second quantisation, as GLOBAL_POSITION_INT carries it.
        v = np.round((np.array(v0) + np.array(a) * t) * 100.0) / 100.0
        out = diff.update(round(t * _NS), v) or out
    assert out is not None
    assert np.allclose(out[1], a, atol=0.12)


def test_the_estimate_is_stamped_mid_span_and_follows_a_step():
    diff = VelocityDifferentiator(lowpass_hz=2.0)
    stamps, values = [], []
    for k in range(60):
        t = k * 0.1
        accel = 0.0 if t < 2.0 else 1.5
        v = (0.0 if t < 2.0 else 1.5 * (t - 2.0), 0.0, 0.0)
        got = diff.update(round(t * _NS), v)
        if got is not None:
            stamps.append(got[0])
            values.append(got[1][0])
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert stamps[-1] < round(5.9 * _NS)  # mid-span, not the newest sample's time
    assert abs(values[-1] - 1.5) < 0.02, "settled on the step within 4 s"
    assert abs(values[5]) < 1e-9, "no acceleration before the step"
    assert accel == 1.5


def test_garbage_gaps_and_glitches_are_dropped():
    diff = VelocityDifferentiator()
    assert diff.update(0, (math.nan, 0.0, 0.0)) is None
    assert diff.update(0, (0.0, 0.0)) is None
    assert diff.rejected == 2
    diff.update(0, (0.0, 0.0, 0.0))
    assert diff.update(-5, (0.0, 0.0, 0.0)) is None  # time going backwards
    assert diff.update(round(0.2 * _NS), (10.0, 0.0, 0.0)) is None  # 50 m/s^2: an EKF reset
    # Differences start again after the step, not across it.
    got = diff.update(round(0.4 * _NS), (10.2, 0.0, 0.0))
    assert got is not None
    assert abs(got[1][0] - 1.0) < 1e-9
    # A 3 s silence restarts the difference: no estimate from across the gap.
    assert diff.update(round(3.2 * _NS), (0.0, 0.0, 0.0)) is None
    got = diff.update(round(3.4 * _NS), (0.2, 0.0, 0.0))
    assert got is not None
    assert abs(got[1][0] - 1.0) < 1e-9

"""SpecificForceIntegral: the mean specific force over a span, what a velocity difference is compared with."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.estimation.specific_force import SpecificForceIntegral

_NS = 1_000_000_000


def _fill(integral: SpecificForceIntegral, f_of_t, t_end_s: float, rate_hz: float = 200.0) -> None:
    dt_s = 1.0 / rate_hz
    for i in range(1, round(t_end_s * rate_hz) + 1):
        t_s = i * dt_s
        # The rectangle rule at the sample: the integral over (t - dt, t] of a smooth force is
        # the force at the middle of the step.
        integral.push(round(t_s * _NS), f_of_t(t_s - 0.5 * dt_s), dt_s)


@settings(max_examples=40, deadline=None)
@given(
    slope=st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3),
    offset=st.lists(st.floats(-12.0, 12.0), min_size=3, max_size=3),
    t0_s=st.floats(0.3, 0.9),
    span_s=st.floats(0.05, 0.4),
)
def test_the_mean_of_a_ramp_is_its_value_at_the_middle_of_the_span(slope, offset, t0_s, span_s):
    a, b = np.array(slope), np.array(offset)
    integral = SpecificForceIntegral(span_s=1.5)
    _fill(integral, lambda t: a * t + b, 1.5)
    mean = integral.mean(round(t0_s * _NS), round((t0_s + span_s) * _NS))
    assert mean is not None
    # Between samples the integral (of a ramp: a parabola) is interpolated linearly: slope x dt^2 / 8 / span.
    np.testing.assert_allclose(mean, a * (t0_s + 0.5 * span_s) + b, atol=1e-4 + 2e-5 * np.abs(a).max() / span_s)


def test_a_span_the_integral_does_not_cover_has_no_mean():
    integral = SpecificForceIntegral(span_s=0.5)
    _fill(integral, lambda t: np.array([0.0, 0.0, -9.81]), 2.0)
    assert integral.mean(round(1.6 * _NS), round(1.8 * _NS)) is not None
    assert integral.mean(round(1.0 * _NS), round(1.2 * _NS)) is None  # older than the history
    assert integral.mean(round(1.9 * _NS), round(2.1 * _NS)) is None  # not yet measured
    assert integral.mean(round(1.8 * _NS), round(1.8 * _NS)) is None  # an empty span
    integral.clear()
    assert integral.mean(round(1.6 * _NS), round(1.8 * _NS)) is None

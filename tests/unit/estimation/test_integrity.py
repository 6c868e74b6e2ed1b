"""The GNSS integrity CUSUM (estimation/integrity.py): its algebra, its bounds, and its detection of a drift."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.estimation.integrity import (
    POSITION_TEST,
    VELOCITY_TEST,
    Cusum,
    CusumConfig,
    IntegrityInput,
    IntegrityLevel,
    IntegrityTest,
    RateTestConfig,
    VelocityWindow,
    VelocityWindowConfig,
    normalised_distance_sq,
    slope_z2,
)

PBVS_COV = (0.09, 0.0, 0.0, 0.09)  # 0.3 m per axis
GNSS_VAR = 1.0  # the 1 m floor


@settings(max_examples=100, deadline=None)
@given(
    st.floats(-50, 50),
    st.floats(-50, 50),
    st.floats(0.01, 5.0),
    st.floats(0.01, 5.0),
    st.floats(-0.99, 0.99),
    st.floats(0.0, 25.0),
)
def test_normalised_distance_is_the_mahalanobis_distance(dn, de, sn, se, rho, gvar):
    cov = np.array([[sn**2, rho * sn * se], [rho * sn * se, se**2]])
    d = np.array([dn, de])
    expected = float(d @ np.linalg.solve(cov + gvar * np.eye(2), d))
    got = normalised_distance_sq((dn, de), cov.ravel(), gvar)
    assert got == pytest.approx(expected, rel=1e-6, abs=1e-9)
    assert got >= 0.0


def test_normalised_distance_refuses_a_singular_or_nan_covariance():
    assert math.isnan(normalised_distance_sq((1.0, 0.0), (0.0, 0.0, 0.0, 0.0), 0.0))
    assert math.isnan(normalised_distance_sq((math.nan, 0.0), PBVS_COV, 1.0))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1e6)), min_size=1, max_size=200))
def test_statistic_stays_in_zero_to_cap_and_one_sample_moves_it_at_most_clip_times_dt(steps):
    cusum = Cusum(POSITION_TEST)
    cfg = POSITION_TEST
    t = 0.0
    for dt, z2 in steps:
        before = cusum.s
        t += dt
        s = cusum.update(t, z2)
        assert 0.0 <= s <= cfg.cap
        assert s - before <= (cfg.z2_max - cfg.k) * cfg.dt_max_s + 1e-12


def test_a_single_outlier_at_5_hz_never_alarms():
    cusum = Cusum(POSITION_TEST)
    for i in range(50):
        cusum.update(i * 0.2, 1.0)
    cusum.update(10.0, 1e6)  # a 1000 m jump, once
    assert cusum.level is not IntegrityLevel.ALARM
    cusum.update(10.2, 1.0)
    assert cusum.level is not IntegrityLevel.ALARM


def test_a_sustained_jump_alarms_within_a_second():
    cusum = Cusum(POSITION_TEST)
    assert cusum.update(0.0, 1e6) == 0.0  # the first sample only starts the clock
    t = 0.0
    while cusum.level is not IntegrityLevel.ALARM:
        t += 0.2
        cusum.update(t, 400.0)
        assert t < 1.0
    assert cusum.zero_t_s == pytest.approx(0.0)  # S left zero after the first sample


def _drift_detection_offset_m(rate_m_s: float, seed: int, dt_s: float = 0.2) -> float:
    """Honest noise (white, 0.7 m per axis GNSS, 0.3 m PBVS), then a drift: the offset at the alarm."""
    rng = np.random.default_rng(seed)
    test = IntegrityTest()
    t = 0.0
    for _ in range(150):  # 30 s honest
        t += dt_s
        d = rng.normal(0.0, 0.76, 2)
        assert test.update(IntegrityInput(t, tuple(d), PBVS_COV, GNSS_VAR)).level is not IntegrityLevel.ALARM
    start = t
    while True:
        t += dt_s
        drift = rate_m_s * (t - start)
        d = rng.normal(0.0, 0.76, 2) + drift / math.sqrt(2.0)
        if test.update(IntegrityInput(t, tuple(d), PBVS_COV, GNSS_VAR)).level is IntegrityLevel.ALARM:
            return drift


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize(("rate_m_s", "bound_m"), [(0.5, 3.3), (0.1, 3.0)])
def test_a_drift_is_caught_before_it_is_far(rate_m_s, bound_m, seed):
    # The bounds of docs/integrity.md: the test's threshold is 2.3 m, plus its 1 s window and h.
    assert _drift_detection_offset_m(rate_m_s, seed) < bound_m


def test_change_point_is_the_drift_start_within_seconds():
    rng = np.random.default_rng(7)
    test = IntegrityTest(rate=RateTestConfig(enabled=False))  # the position test's own change point
    t = 0.0
    status = None
    for i in range(400):
        t = i * 0.2
        drift = max(0.0, 0.5 * (t - 30.0))
        status = test.update(IntegrityInput(t, (drift + rng.normal(0, 0.5), rng.normal(0, 0.5)), PBVS_COV, GNSS_VAR))
        if status.level is IntegrityLevel.ALARM:
            break
    assert status is not None
    assert status.level is IntegrityLevel.ALARM
    assert status.cause == "position"
    assert 30.0 <= status.drift_start_t_s <= 35.0


def test_honest_white_disagreement_exactly_normalised_never_alarms_in_an_hour():
    # The worst honest case for the test: white differences whose variance is exactly the one
    # assumed (z^2 ~ chi2(2) per sample); the window mean and k = 5 keep S at 0 (docs/integrity.md).
    rng = np.random.default_rng(11)
    test = IntegrityTest()
    sigma = math.sqrt(PBVS_COV[0] + GNSS_VAR)
    worst = 0.0
    for i in range(5 * 3600):
        d = rng.normal(0.0, sigma, 2)
        worst = max(worst, test.update(IntegrityInput(i * 0.2, (d[0], d[1]), PBVS_COV, GNSS_VAR)).s_position)
    assert worst < POSITION_TEST.h_watch


def test_velocity_offset_alarms_on_its_own():
    test = IntegrityTest()
    status = None
    for i in range(20):
        status = test.update(IntegrityInput(i * 0.2, (0.0, 0.0), PBVS_COV, GNSS_VAR, (2.0, 0.0), 0.1))
    assert status is not None
    assert status.level is IntegrityLevel.ALARM
    assert status.cause == "velocity"


def _fly_window(window: VelocityWindow, t_end_s: float, position, velocity, gnss_offset=(0.0, 0.0), rng=None):
    """PBVS positions at 30 Hz and GNSS velocities at 5 Hz of one motion; the difference at ``t_end_s``."""
    for i in range(round(t_end_s * 30) + 1):
        t = i / 30.0
        noise = (0.0, 0.0) if rng is None else tuple(rng.normal(0.0, 0.02, 2))
        window.add_pbvs(t, tuple(np.add(position(t), noise)))
    for i in range(round(t_end_s * 5) + 1):
        t = i / 5.0
        noise = (0.0, 0.0) if rng is None else tuple(rng.normal(0.0, 0.05, 2))
        window.add_gnss(t, tuple(np.add(np.add(velocity(t), gnss_offset), noise)), 0.3)
    return window.difference(t_end_s)


@settings(max_examples=60, deadline=None)
@given(st.floats(-10, 10), st.floats(-10, 10), st.floats(-3, 3), st.floats(-3, 3), st.floats(-2, 2), st.floats(-2, 2))
def test_velocity_window_sees_no_difference_in_one_accelerating_motion(vn, ve, an, ae, on, oe):
    # p = v t + a t^2 / 2 seen by both sides: the slope of the positions is the velocity at their
    # mean time, and the GNSS's read off its own line there; only the GNSS's offset is left.
    window = VelocityWindow()

    def position(t):
        return (vn * t + 0.5 * an * t * t, ve * t + 0.5 * ae * t * t)

    def velocity(t):
        return (vn + an * t, ve + ae * t)

    dv, var = _fly_window(window, 3.0, position, velocity, (on, oe))
    assert dv[0] == pytest.approx(on, abs=1e-6)
    assert dv[1] == pytest.approx(oe, abs=1e-6)
    # GNSS floor over its samples, the honest allowance, and the latency's share of the acceleration;
    # above them only the positions' scatter about their line: a t^2 / 2 leaves T^4 / 180 of it.
    floor = 0.09 / 5 + 0.1**2 + (math.hypot(an, ae) * 0.1) ** 2
    curvature = 12.0 * (math.hypot(an, ae) / 2.0) ** 2 / 180.0 / 3.0
    assert floor * (1.0 - 1e-9) <= var <= floor + curvature + 1e-12


def test_velocity_window_half_a_metre_per_second_stands_out_of_honest_noise():
    rng = np.random.default_rng(3)

    def position(t):
        return (1.5 * t, 0.3 * math.sin(t))

    def velocity(t):
        return (1.5, 0.3 * math.cos(t))

    honest = [_fly_window(VelocityWindow(), t, position, velocity, rng=rng) for t in np.arange(2.0, 12.0, 0.5)]
    spoofed = [
        _fly_window(VelocityWindow(), t, position, velocity, (0.35, 0.35), rng) for t in np.arange(2.0, 12.0, 0.5)
    ]
    z2_honest = [(dv[0] ** 2 + dv[1] ** 2) / var for dv, var in honest]
    z2_spoofed = [(dv[0] ** 2 + dv[1] ** 2) / var for dv, var in spoofed]
    assert max(z2_honest) < 2.0
    assert min(z2_spoofed) > VELOCITY_TEST.k


def test_velocity_window_needs_both_sides_recent_and_spanning_the_window():
    window = VelocityWindow(VelocityWindowConfig(window_s=1.0))
    for i in range(31):
        window.add_pbvs(i / 30.0, (0.0, 0.0))
    assert math.isnan(window.difference(1.0)[1])  # no GNSS yet
    for i in range(6):
        window.add_gnss(i / 5.0, (0.0, 0.0), 0.3)
    assert math.isfinite(window.difference(1.0)[1])
    assert math.isnan(window.difference(2.5)[1])  # nothing in the window ending there
    window.add_pbvs(2.0, (5.0, 0.0))  # after a gap the window starts again: one sample is no slope
    window.add_gnss(2.0, (0.0, 0.0), 0.3)
    assert math.isnan(window.difference(2.0)[1])
    window.clear_pbvs()
    assert math.isnan(window.difference(1.0)[1])


def test_velocity_window_starts_the_slope_again_after_a_few_lost_frames():
    # The filter coasts through lost frames on its velocity (the FC's) and jumps back at the next
    # fix: a slope across the jump would read 0.3 m in 0.2 s as a velocity.
    window = VelocityWindow()
    for i in range(60):
        t = i / 30.0
        if 1.0 < t < 1.2:
            continue  # six frames lost
        window.add_pbvs(t, (0.3 if t >= 1.2 else 0.0, 0.0))
    for i in range(11):
        window.add_gnss(i / 5.0, (0.0, 0.0), 0.3)
    dv, var = window.difference(1.9)
    assert math.isfinite(var)
    assert abs(dv[0]) < 1e-9  # only the positions after the gap: at rest
    assert math.isnan(window.difference(1.25)[1])  # too few since the gap


def test_config_refuses_inverted_levels():
    with pytest.raises(ValueError, match="h_watch"):
        CusumConfig(h_watch=3.0, h=2.0)
    with pytest.raises(ValueError, match="z2_max"):
        CusumConfig(k=5.0, z2_max=4.0)


def test_outliers_just_after_a_gap_never_alarm():
    # GNSS back from a bad spell (or PBVS from a lost landmark): its first fixes carry the old error.
    test = IntegrityTest()
    for i in range(50):
        test.update(IntegrityInput(i * 0.2, (0.3, 0.0), PBVS_COV, GNSS_VAR))
    for t in (20.0, 20.2):  # 10 s later, two fixes 40 m off, then honest again
        assert test.update(IntegrityInput(t, (40.0, 0.0), PBVS_COV, GNSS_VAR)).level is not IntegrityLevel.ALARM
    for i in range(20):
        status = test.update(IntegrityInput(20.4 + i * 0.2, (0.3, 0.0), PBVS_COV, GNSS_VAR))
        assert status.level is not IntegrityLevel.ALARM


@settings(max_examples=60, deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(0.05, 1.0), st.integers(0, 10_000))
def test_slope_z2_is_the_least_squares_slope_over_its_scatter_and_allowance(bn, be, sigma, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(25) * 0.2
    d = np.column_stack([bn * t, be * t]) + rng.normal(0.0, sigma, (25, 2))
    fits = [np.polyfit(t, d[:, axis], 1) for axis in (0, 1)]
    resid = np.concatenate([d[:, axis] - np.polyval(fits[axis], t) for axis in (0, 1)])
    s2 = float(resid @ resid) / (2 * (25 - 2))
    var = s2 / float(((t - t.mean()) ** 2).sum()) + 0.1**2 + (0.3 / t[-1]) ** 2
    expected = (fits[0][0] ** 2 + fits[1][0] ** 2) / var
    assert slope_z2(t, d, 0.1, lag_spread_m=0.3) == pytest.approx(expected, rel=1e-9)


def _ramp_alarm(test: IntegrityTest, rate_m_s: float, seed: int, honest_s: float = 30.0) -> tuple[float, str]:
    """White honest noise (0.76 m per axis), then a drift from zero: (seconds into it, cause) at the alarm."""
    rng = np.random.default_rng(seed)
    for i in range(100_000):
        t = i * 0.2
        drift = rate_m_s * max(0.0, t - honest_s)
        d = rng.normal(0.0, 0.76, 2) + drift / math.sqrt(2.0)
        status = test.update(IntegrityInput(t, (d[0], d[1]), PBVS_COV, GNSS_VAR))
        if status.level is IntegrityLevel.ALARM:
            assert t > honest_s, "an alarm on honest noise"
            return t - honest_s, status.cause
    raise AssertionError("never detected")


@pytest.mark.parametrize("seed", range(5))
def test_a_steady_drift_is_caught_by_its_rate_well_before_its_size(seed):
    after_s, cause = _ramp_alarm(IntegrityTest(), 0.5, seed)
    without_s, _ = _ramp_alarm(IntegrityTest(rate=RateTestConfig(enabled=False)), 0.5, seed)
    assert cause == "drift rate"
    assert after_s < without_s
    assert 0.5 * after_s < 2.6  # the size test alone needs about 3 m (docs/integrity.md)


def test_a_steep_fit_near_zero_difference_does_not_count():
    # A slope across a difference that stays within its own 1 sigma is noise, however steep the fit.
    test = IntegrityTest()
    worst = 0.0
    for i in range(600):
        t = i * 0.2
        d = 0.3 * math.sin(2.0 * math.pi * t / 8.0)  # 0.24 m/s at its steepest, |d| <= 0.3 m
        worst = max(worst, test.update(IntegrityInput(t, (d, -d), PBVS_COV, GNSS_VAR)).s_rate)
    assert worst == 0.0


def test_a_speed_change_is_allowed_for_in_the_rate():
    t = np.arange(25) * 0.2
    lag = np.linspace(0.0, 0.2, 25)  # 0 to 2 m/s with a 0.1 s GNSS latency
    d = np.column_stack([lag, np.zeros(25)])
    # The d it moves is the lag's change: with the allowance its slope is no evidence.
    assert slope_z2(t, d, 0.01) > RateTestConfig().cusum.k
    assert slope_z2(t, d, 0.01, lag_spread_m=0.2) < 1.5

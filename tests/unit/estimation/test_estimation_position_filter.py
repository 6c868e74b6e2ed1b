"""Position filter: consistency over 200 Monte-Carlo runs, gating, coasting, resets, chi-square."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.config.estimation import FilterConfig
from pbvs_companion.estimation.chi2 import chi2_cdf, chi2_ppf
from pbvs_companion.estimation.position_filter import Outcome, PositionFilter
from pbvs_companion.messages import Fix
from pbvs_companion.model.geodesy import local_ne_m, offset_ne_to_geodetic
from pbvs_companion.sim.fixtures import position_filter_monte_carlo

REF = (26.054807, 119.198058, 10.0)


def _fix(t_s: float, north_m: float, east_m: float, sigma_m: float = 0.3, alt_m: float = 13.5) -> Fix:
    lat, lon = offset_ne_to_geodetic(REF[0], REF[1], north_m, east_m)
    return Fix(round(t_s * 1e9), 0, lat, lon, alt_m, north_m, east_m, (sigma_m**2, 0.0, 0.0, sigma_m**2), 0.2)


@pytest.mark.parametrize(
    ("p", "df", "expected"), [(0.999, 2, 13.8155), (0.999, 3, 16.2662), (0.95, 1, 3.8415), (0.975, 800, 880.275)]
)
def test_chi2_quantiles(p: float, df: int, expected: float) -> None:
    assert chi2_ppf(p, df) == pytest.approx(expected, rel=2e-4)
    assert chi2_cdf(chi2_ppf(p, df), df) == pytest.approx(p, abs=1e-9)


def test_nees_consistent_over_200_runs_with_5_percent_outliers() -> None:
    result = position_filter_monte_carlo(runs=200, steps=40, outlier_rate=0.05, seed=3)
    lo, hi = result.nees_bounds
    settled = result.mean_nees[10:]
    assert lo <= float(settled.mean()) <= hi
    # 95% bounds: about 95% of the steps inside; 80% leaves room for the steps' correlation.
    assert result.fraction_in_bounds >= 0.8
    assert result.outliers > 300
    assert result.outliers_rejected >= 0.99 * result.outliers
    assert result.good_rejected <= 0.005 * result.good  # the 99.9% gate
    # No bias from the outliers: the mean error is within 4 standard errors of zero.
    assert np.all(np.abs(result.mean_error_ne_m) <= 4.0 * result.mean_error_sigma_m)
    assert result.mean_nis == pytest.approx(2.0, rel=0.1)


def test_velocity_estimate_and_geodetic_output() -> None:
    filt = PositionFilter(FilterConfig(error_correlation_s=0.0), *REF)
    rng = np.random.default_rng(0)
    for k in range(100):
        t = k / 10.0
        filt.update(_fix(t, 5.0 + 2.0 * t + rng.normal(0, 0.3), -3.0 - 1.0 * t + rng.normal(0, 0.3)))
    est = filt.estimate(round(9.95e9))
    assert est is not None
    assert est.healthy
    assert est.vel_ned_m_s[0] == pytest.approx(2.0, abs=0.3)
    assert est.vel_ned_m_s[1] == pytest.approx(-1.0, abs=0.3)
    north, east = local_ne_m(REF[0], REF[1], est.lat_deg, est.lon_deg)
    assert north == pytest.approx(5.0 + 2.0 * 9.95, abs=0.4)
    assert east == pytest.approx(-3.0 - 9.95, abs=0.4)
    assert est.sigma_down_m == pytest.approx(0.2)
    assert 0.0 < est.cov_ne_m2[0] < 0.09


def test_coasting_limit_then_reset_on_the_next_fix() -> None:
    filt = PositionFilter(FilterConfig(coast_limit_s=1.0), *REF)
    assert filt.estimate(0) is None
    assert filt.update(_fix(0.0, 1.0, 1.0)) is Outcome.INITIALISED
    assert filt.update(_fix(0.1, 1.0, 1.0)) is Outcome.ACCEPTED
    assert filt.estimate(round(1.05e9)) is not None
    assert filt.estimate(round(1.15e9)) is None  # no output after 1 s without an accepted fix
    assert filt.update(_fix(3.0, 20.0, 1.0)) is Outcome.RESET
    est = filt.estimate(round(3.0e9))
    assert est is not None
    assert est.reset_counter == 1


def test_gate_rejects_then_resets_after_a_run_of_rejections() -> None:
    filt = PositionFilter(FilterConfig(reset_after_rejections=4), *REF)
    for k in range(20):
        filt.update(_fix(k * 0.1, 0.0, 0.0))
    assert filt.update(_fix(2.0, 15.0, 0.0)) is Outcome.REJECTED
    assert filt.last_nis > filt.gate_nis[2]
    # The landmark really moved (wrong survey, or a new landmark): after 4 rejections, re-initialise.
    outcomes = [filt.update(_fix(2.1 + 0.1 * k, 15.0, 0.0)) for k in range(3)]
    assert outcomes == [Outcome.REJECTED, Outcome.REJECTED, Outcome.RESET]
    assert filt.counters.rejected == 4
    assert filt.counters.resets == 1
    est = filt.estimate(round(2.3e9))
    assert est is not None
    assert est.reset_counter == 1
    assert local_ne_m(REF[0], REF[1], est.lat_deg, est.lon_deg)[0] == pytest.approx(15.0, abs=0.01)


def test_out_of_order_and_invalid_fixes_are_counted_and_dropped() -> None:
    filt = PositionFilter(FilterConfig(error_correlation_s=0.0), *REF)
    filt.update(_fix(1.0, 0.0, 0.0))
    assert filt.update(_fix(0.5, 0.0, 0.0)) is Outcome.OUT_OF_ORDER
    bad = Fix(round(1.1e9), 0, REF[0], REF[1], 12.0, 0.0, 0.0, (math.nan, 0.0, 0.0, 1.0))
    assert filt.update(bad) is Outcome.INVALID
    assert filt.counters.out_of_order == 1
    assert filt.counters.invalid == 1


def test_track_down_estimates_altitude() -> None:
    filt = PositionFilter(FilterConfig(track_down=True, error_correlation_s=0.0), *REF)
    for k in range(50):
        filt.update(_fix(k * 0.1, 1.0, 2.0, alt_m=13.5 + 0.5 * k * 0.1))
    est = filt.estimate(round(4.9e9))
    assert est is not None
    assert est.alt_m == pytest.approx(13.5 + 0.5 * 4.9, abs=0.2)
    assert est.vel_ned_m_s[2] == pytest.approx(-0.5, abs=0.2)  # climbing: down velocity negative
    assert est.sigma_down_m < 0.2


def test_time_correlated_fix_errors_keep_the_filter_honest_only_with_decorrelation() -> None:
    # 30 fixes/s whose errors wander with a 0.5 s correlation time (as attitude and height do):
    # taken as independent the filter is several times too sure of itself (NEES >> 4); with
    # error_correlation_s it stays near the ideal 4 (two positions and two velocities).
    kw = {"runs": 60, "steps": 240, "rate_hz": 30.0, "outlier_rate": 0.0, "fix_error_tau_s": 0.5, "seed": 4}
    naive = position_filter_monte_carlo(error_correlation_s=0.0, **kw)
    honest = position_filter_monte_carlo(error_correlation_s=0.5, **kw)
    naive_nees = float(np.mean(naive.mean_nees[30:]))
    honest_nees = float(np.mean(honest.mean_nees[30:]))
    assert naive_nees > 10.0, naive_nees
    assert 1.5 < honest_nees < 8.0, honest_nees


def _manoeuvre(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A weave: 1.5 m/s^2 peaks, the manoeuvres a constant-velocity model cannot foresee."""
    w = 2.0 * math.pi / 6.0
    pos = np.array([3.0 * math.sin(w * t_s), 2.0 * math.cos(1.3 * w * t_s)])
    vel = np.array([3.0 * w * math.cos(w * t_s), -2.6 * w * math.sin(1.3 * w * t_s)])
    return pos, vel


def _weave_rms(
    velocity_sigma_m_s: float | None, velocity_offset_m_s: float = 0.0, seed: int = 0
) -> tuple[float, PositionFilter]:
    config = FilterConfig(velocity_sigma_m_s=velocity_sigma_m_s or 0.1, error_correlation_s=0.0)
    filt = PositionFilter(config, *REF)
    rng = np.random.default_rng(seed)
    errors = []
    for k in range(600):
        t = k / 30.0
        pos, vel = _manoeuvre(t)
        fix = _fix(t, *(pos + rng.normal(0.0, 0.05, 2)), sigma_m=0.05)
        velocity = None
        if velocity_sigma_m_s is not None:
            velocity = np.append(vel + velocity_offset_m_s + rng.normal(0.0, velocity_sigma_m_s, 2), 0.0)
        filt.update(fix, velocity)
        est = filt.estimate(fix.t_ns)
        assert est is not None
        if k >= 60:
            errors.append(np.hypot(*(np.array(local_ne_m(REF[0], REF[1], est.lat_deg, est.lon_deg)) - pos)))
    return float(np.sqrt(np.mean(np.square(errors)))), filt


def test_an_independent_velocity_removes_the_lag_of_a_manoeuvre() -> None:
    alone, _ = _weave_rms(None)
    aided, filt = _weave_rms(0.05)
    assert aided < 0.6 * alone
    assert filt.counters.velocity_accepted > 500
    assert filt.counters.velocity_rejected < 10


def test_a_velocity_at_odds_with_the_fixes_is_rejected_and_changes_nothing() -> None:
    alone, _ = _weave_rms(None)
    wrong, filt = _weave_rms(0.05, velocity_offset_m_s=5.0)
    assert filt.counters.velocity_rejected > 500
    assert wrong == pytest.approx(alone, rel=0.05)
    filt.update(_fix(20.1, 0.0, 0.0), np.array([math.nan, 0.0, 0.0]))
    assert filt.counters.velocity_rejected > 500


def _slow_fix(t_s: float, z: np.ndarray, R: np.ndarray, slow: np.ndarray | None) -> Fix:
    lat, lon = offset_ne_to_geodetic(REF[0], REF[1], float(z[0]), float(z[1]))
    return Fix(
        round(t_s * 1e9),
        0,
        lat,
        lon,
        13.5,
        float(z[0]),
        float(z[1]),
        tuple(float(v) for v in R.ravel()),  # type: ignore[arg-type]
        0.2,
        None if slow is None else tuple(float(v) for v in slow.ravel()),  # type: ignore[arg-type]
    )


def test_slow_fix_errors_are_carried_by_the_reported_covariance() -> None:
    # 30 fixes/s whose error is mostly a bias wandering over 5 s (azimuth and height) and a little
    # white noise. The filter's own covariance averages the bias away (NEES far above the ideal 4);
    # the reported one, the consider analysis, keeps it. The truth flies straight and level, as
    # the filter's small process noise says.
    config = FilterConfig(
        accel_psd_m2_s3=0.01, error_correlation_s=0.0, slow_error_correlation_s=5.0, fast_error_correlation_s=0.0
    )
    rng = np.random.default_rng(7)
    slow = np.array([[0.3, 0.05], [-0.1, 0.2]])  # m per sigma of each slow error
    R = slow @ slow.T + 0.1**2 * np.eye(2)
    rate_hz, runs, steps = 30.0, 60, 300
    keep = math.exp(-1.0 / (rate_hz * 5.0))
    reported, own = [], []
    for _ in range(runs):
        filt = PositionFilter(config, *REF)
        pos0, vel = rng.uniform(-10.0, 10.0, 2), rng.normal(0.0, 1.0, 2)
        bias = rng.normal(size=2)
        for k in range(steps):
            t = k / rate_hz
            bias = keep * bias + math.sqrt(1.0 - keep * keep) * rng.normal(size=2)
            truth = np.concatenate([pos0 + vel * t, vel])
            z = truth[:2] + slow @ bias + rng.normal(0.0, 0.1, 2)
            assert filt.update(_slow_fix(t, z, R, slow)) in (Outcome.INITIALISED, Outcome.ACCEPTED)
            if k >= steps // 2:
                err = filt.state - truth
                reported.append(filt.nees(truth))
                own.append(float(err @ np.linalg.solve(filt.kf.P, err)))
    assert 3.0 < float(np.mean(reported)) < 5.5, np.mean(reported)
    assert float(np.mean(own)) > 15.0, np.mean(own)


def test_three_slow_errors_azimuth_height_and_tilt_are_all_carried() -> None:
    # As above with the tilt's slow part as a third column (Fix.slow_ne_m 2 x 3): the AHRS's tilt
    # error wanders over seconds too, and the fixes' errors here are mostly it.
    config = FilterConfig(
        accel_psd_m2_s3=0.01, error_correlation_s=0.0, slow_error_correlation_s=5.0, fast_error_correlation_s=0.0
    )
    rng = np.random.default_rng(11)
    slow = np.array([[0.05, 0.02, 0.3], [-0.02, 0.05, 0.2]])
    R = slow @ slow.T + 0.05**2 * np.eye(2)
    rate_hz, runs, steps = 30.0, 40, 300
    keep = math.exp(-1.0 / (rate_hz * 5.0))
    reported, two_columns = [], []
    for _ in range(runs):
        filt = PositionFilter(config, *REF)
        old = PositionFilter(config, *REF)  # told of the azimuth and height only
        pos0, vel = rng.uniform(-10.0, 10.0, 2), rng.normal(0.0, 1.0, 2)
        bias = rng.normal(size=3)
        for k in range(steps):
            t = k / rate_hz
            bias = keep * bias + math.sqrt(1.0 - keep * keep) * rng.normal(size=3)
            truth = np.concatenate([pos0 + vel * t, vel])
            z = truth[:2] + slow @ bias + rng.normal(0.0, 0.05, 2)
            assert filt.update(_slow_fix(t, z, R, slow)) in (Outcome.INITIALISED, Outcome.ACCEPTED)
            old.update(_slow_fix(t, z, R, slow[:, :2]))
            if k >= steps // 2:
                reported.append(filt.nees(truth))
                two_columns.append(old.nees(truth))
    # Ideal 4; 40 runs of a 5-s bias over 10 s leave the mean a wide spread (seed 11: 2.7).
    assert 2.0 < float(np.mean(reported)) < 6.0, np.mean(reported)
    assert float(np.mean(two_columns)) > 4.0 * float(np.mean(reported)), (np.mean(two_columns), np.mean(reported))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), slow_share=st.floats(0.0, 1.0))
def test_the_slow_errors_change_the_reported_covariance_not_the_estimate(seed: int, slow_share: float) -> None:
    # The estimate is the filter's own; only its reported covariance (and NEES) considers them.
    rng = np.random.default_rng(seed)
    plain = PositionFilter(FilterConfig(slow_error_correlation_s=0.0), *REF)
    considered = PositionFilter(FilterConfig(), *REF)
    t = 0.0
    for _ in range(40):
        t += rng.uniform(0.01, 0.3)
        A = rng.normal(0.0, 0.3, (2, 2))
        slow = math.sqrt(slow_share) * A
        R = A @ A.T + 0.05**2 * np.eye(2)
        z = rng.normal(0.0, 0.5, 2)
        velocity = rng.normal(0.0, 0.2, 3) if rng.random() < 0.5 else None
        assert plain.update(_slow_fix(t, z, R, None), velocity) == considered.update(_slow_fix(t, z, R, slow), velocity)
        np.testing.assert_allclose(considered.state, plain.state, rtol=0, atol=1e-12)
        # Switched off, the reported covariance is the filter's own (Joseph-form) one.
        np.testing.assert_allclose(plain.error_covariance, plain.kf.P, rtol=1e-9, atol=1e-12)


def test_a_slow_part_larger_than_the_fix_covariance_is_not_believed() -> None:
    plain = PositionFilter(FilterConfig(), *REF)  # fixes without a slow part
    garbage = PositionFilter(FilterConfig(), *REF)
    R = 0.2**2 * np.eye(2)
    for k in range(10):
        z = np.array([0.01 * k, 0.0])
        plain.update(_slow_fix(0.1 * k, z, R, None))
        garbage.update(_slow_fix(0.1 * k, z, R, np.diag([0.3, 0.1])))
    np.testing.assert_allclose(garbage.error_covariance, plain.error_covariance, rtol=1e-12)

"""Height filter carried by the FC's vertical velocity when no accelerometer samples come."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbvs_companion.config.estimation import HeightConfig
from pbvs_companion.estimation.height import HeightEstimator, _VelocityLine
from pbvs_companion.messages import BaroSample, GnssReport
from pbvs_companion.model.atmosphere import GRAVITY_M_S2, altitude_pressure_pa

LANDMARK_ALT_M = 10.0
_NS = 1_000_000_000
_RAY_COSINE = math.cos(math.radians(70.0))


def _climb(t_s: float) -> tuple[float, float]:
    """Height and climb rate: a 4 m hover, then 2 m up in 4 s (raised cosine) from 20 s."""
    if t_s < 20.0:
        return 4.0, 0.0
    if t_s > 24.0:
        return 6.0, 0.0
    u = (t_s - 20.0) / 4.0
    return 4.0 + 1.0 - math.cos(math.pi * u), math.pi / 4.0 * math.sin(math.pi * u)


def _fly(config: HeightConfig, seed: int, *, velocity: bool, end_s: float = 40.0) -> np.ndarray:
    """Baro and FC velocity at 10 Hz (the velocity's error Gauss-Markov, 0.05 m/s over 2 s), ranges
    at 30 Hz along a 70-deg ray (0.5 % of range); rows (t, error, sigma) of the height at exposures
    50 ms before each range, from 10 s on."""
    rng = np.random.default_rng(seed)
    est = HeightEstimator(config, LANDMARK_ALT_M)
    velocity_error, keep = 0.0, math.exp(-0.1 / 2.0)
    out = []
    for k in range(round(end_s * 300.0)):
        t_s = k / 300.0
        t_ns = round(t_s * _NS)
        h, climb = _climb(t_s)
        if k % 30 == 0:
            velocity_error = keep * velocity_error + 0.05 * math.sqrt(1.0 - keep**2) * rng.standard_normal()
            if velocity:
                est.update_vertical_velocity(t_ns, climb + velocity_error)
            est.update_baro(BaroSample(t_ns, altitude_pressure_pa(LANDMARK_ALT_M + h + rng.normal(0.0, 0.15)), 20.0))
            if k == 0:
                est.update_gnss(GnssReport(t_ns, 3, 0.8, 1.0, 12, 26.0, 119.0, LANDMARK_ALT_M + h))
        if k % 10 == 5 and t_s > 2.0:
            sigma_m = 0.005 * h / _RAY_COSINE
            est.update_pnp_range(t_ns, h / _RAY_COSINE + rng.normal(0.0, sigma_m), sigma_m, _RAY_COSINE)
            if t_s > 10.0:
                e = est.estimate(t_ns - 50_000_000)
                assert e is not None
                out.append((t_s, e.height_above_landmark_m - _climb(t_s - 0.05)[0], e.sigma_m))
    return np.array(out)


def test_the_fc_velocity_carries_the_height_surer_and_as_honestly_as_the_manoeuvre_model() -> None:
    with_velocity = np.vstack([_fly(HeightConfig(), seed, velocity=True) for seed in range(3)])
    without = np.vstack([_fly(HeightConfig(), seed, velocity=False) for seed in range(3)])
    for rows in (with_velocity, without):
        nees = float(np.mean((rows[:, 1] / rows[:, 2]) ** 2))
        assert 0.3 < nees < 2.0
    rms = [math.sqrt(float(np.mean(rows[:, 1] ** 2))) for rows in (with_velocity, without)]
    sigma = [math.sqrt(float(np.mean(rows[:, 2] ** 2))) for rows in (with_velocity, without)]
    assert rms[0] < 0.9 * rms[1]
    assert sigma[0] < 0.85 * sigma[1]


def test_the_fc_velocity_input_can_be_turned_off() -> None:
    off = _fly(HeightConfig(fc_velocity_input=False), 1, velocity=True, end_s=15.0)
    never = _fly(HeightConfig(), 1, velocity=False, end_s=15.0)
    np.testing.assert_allclose(off, never)


def test_with_accelerometer_samples_the_fc_velocity_changes_nothing() -> None:
    estimators = [HeightEstimator(HeightConfig(), LANDMARK_ALT_M) for _ in range(2)]
    for k in range(2000):
        t_ns = k * 5_000_000
        for i, est in enumerate(estimators):
            est.update_vertical_accel(t_ns, -GRAVITY_M_S2 - 0.2)
            if i == 1 and k % 20 == 0:
                est.update_vertical_velocity(t_ns, 0.7)
            if k % 4 == 0:
                est.update_baro(BaroSample(t_ns, altitude_pressure_pa(LANDMARK_ALT_M + 5.0), 20.0))
            if k == 0:
                est.update_gnss(GnssReport(0, 3, 0.8, 1.0, 12, 26.0, 119.0, LANDMARK_ALT_M + 5.0))
    a, b = (est.estimate(k * 5_000_000) for est in estimators)
    assert a == b


def test_when_the_fc_velocity_stops_the_rate_is_the_last_input_plus_its_error() -> None:
    est = HeightEstimator(HeightConfig(), LANDMARK_ALT_M)
    est.update_baro(BaroSample(0, altitude_pressure_pa(LANDMARK_ALT_M + 5.0), 20.0))
    est.update_gnss(GnssReport(0, 3, 0.8, 1.0, 12, 26.0, 119.0, LANDMARK_ALT_M + 5.0))
    for k in range(1, 21):  # climbing at 1 m/s for 2 s
        t_ns = k * 100_000_000
        est.update_vertical_velocity(t_ns, 1.0)
        est.update_baro(BaroSample(t_ns + 1, altitude_pressure_pa(LANDMARK_ALT_M + 5.0 + k * 0.1), 20.0))
    assert est._velocity_input
    climbed = est.estimate(est.t_ns or 0)
    assert climbed is not None
    assert climbed.height_above_landmark_m == pytest.approx(7.0, abs=0.05)
    # While the input: the rate state is the FC velocity's error, small.
    assert abs(float(est.kf.x[1, 0])) < 0.1
    # The stream stops: the rate is absolute again, the FC's 1 m/s plus the error estimated.
    error = float(est.kf.x[1, 0])
    # It is left where the line ends, 0.5 s past the newest sample; the climb goes on.
    est.update_baro(BaroSample(3_000_000_000, altitude_pressure_pa(LANDMARK_ALT_M + 8.0), 20.0))
    assert not est._velocity_input
    assert est._velocity_left_ns == 2_500_000_000
    assert float(est.kf.x[1, 0]) == pytest.approx(1.0 + error, abs=0.05)


def test_a_new_velocity_sample_moves_the_height_by_what_the_carried_on_line_missed() -> None:
    est = HeightEstimator(HeightConfig(), LANDMARK_ALT_M)
    est.update_baro(BaroSample(0, altitude_pressure_pa(LANDMARK_ALT_M + 5.0), 20.0))
    est.update_gnss(GnssReport(0, 3, 0.8, 1.0, 12, 26.0, 119.0, LANDMARK_ALT_M + 5.0))
    est.update_vertical_velocity(100_000_000, 0.0)
    est.update_vertical_velocity(200_000_000, 0.0)
    est.update_baro(BaroSample(200_000_001, altitude_pressure_pa(LANDMARK_ALT_M + 5.0), 20.0))
    est.update_baro(BaroSample(300_000_000, altitude_pressure_pa(LANDMARK_ALT_M + 5.0), 20.0))
    before = est.estimate(300_000_000)
    assert before is not None
    # Carried on at 0 to 0.3 s; the sample at 0.3 s says 1 m/s: the line rose evenly from 0.2 s.
    est.update_vertical_velocity(300_000_000 - 1, 1.0)
    after = est.estimate(300_000_000)
    assert after is not None
    assert after.height_above_landmark_m - before.height_above_landmark_m == pytest.approx(0.05, abs=1e-3)


def test_the_velocity_line_integrates_exactly_and_knows_where_it_is_known() -> None:
    line = _VelocityLine()
    for t_s, v in ((0.0, 0.0), (0.1, 1.0), (0.2, 1.0), (0.3, 0.0)):
        assert line.add(round(t_s * _NS), v)
    assert not line.add(round(0.3 * _NS), 5.0)  # not newer: ignored
    assert line.integral_m(0, round(0.3 * _NS)) == pytest.approx(0.2)
    assert line.integral_m(round(0.3 * _NS), 0) == pytest.approx(-0.2)
    # Past the newest: carried on along the newest two (falling at 10 m/s^2), within the gap.
    assert line.at(round(0.35 * _NS)) == pytest.approx(-0.5)
    assert line.covers(round(0.7 * _NS))
    assert not line.covers(round(0.9 * _NS))
    assert not line.covers(-1)

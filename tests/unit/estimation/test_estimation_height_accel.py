"""Height filter driven by the vertical specific force: climbs, bias, timeouts, back-extrapolation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbvs_companion.config.estimation import HeightConfig
from pbvs_companion.estimation.height import HeightEstimator
from pbvs_companion.messages import BaroSample, GnssReport
from pbvs_companion.model.atmosphere import GRAVITY_M_S2, altitude_pressure_pa

LANDMARK_ALT_M = 10.0
_NS = 1_000_000_000


def _climb(t_s: float) -> tuple[float, float]:
    """Height and up-acceleration of a 2 m climb in 2 s (raised cosine), starting at 20 s."""
    if t_s < 20.0:
        return 5.0, 0.0
    if t_s > 22.0:
        return 7.0, 0.0
    u = (t_s - 20.0) / 2.0
    return 5.0 + 1.0 * (1.0 - math.cos(math.pi * u)), (math.pi / 2.0) ** 2 * math.cos(math.pi * u)


def _fly(est: HeightEstimator, accel: bool, accel_bias_m_s2: float = 0.0, seed: int = 0, end_s: float = 30.0):
    """Baro 50 Hz (0.15 m), GNSS 5 Hz for the first 15 s, accel 200 Hz; returns (t, err) after 15 s."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(round(end_s * 200.0)):
        t = k / 200.0
        t_ns = round(t * _NS)
        h, a_up = _climb(t)
        if accel:
            est.update_vertical_accel(t_ns, -a_up - GRAVITY_M_S2 + accel_bias_m_s2 + rng.normal(0.0, 0.05))
        if k % 4 == 0:
            p = altitude_pressure_pa(LANDMARK_ALT_M + h + rng.normal(0.0, 0.15))
            est.update_baro(BaroSample(t_ns, p, 20.0))
            if t < 15.0 and k % 40 == 0:
                est.update_gnss(GnssReport(t_ns, 3, 0.8, 1.0, 12, 26.0, 119.0, LANDMARK_ALT_M + h + rng.normal(0, 1.0)))
            if t >= 15.0:
                e = est.estimate(t_ns)
                assert e is not None
                out.append((t, e.height_above_landmark_m - h, e.sigma_m))
    return np.array(out)


def test_accel_aiding_follows_a_climb_that_the_unaided_filter_lags_or_passes_noise() -> None:
    aided = _fly(HeightEstimator(HeightConfig(baro_noise_m=0.15), LANDMARK_ALT_M), accel=True)
    unaided = _fly(HeightEstimator(HeightConfig(baro_noise_m=0.15), LANDMARK_ALT_M), accel=False)
    # Relative to the level before the climb (the GNSS reference offset is common to both).
    aided_rel = aided[:, 1] - aided[0:200, 1].mean()
    unaided_rel = unaided[:, 1] - unaided[0:200, 1].mean()
    assert np.max(np.abs(aided_rel)) < 0.12
    assert np.max(np.abs(aided_rel)) < 0.6 * np.max(np.abs(unaided_rel))


def test_accel_bias_and_gravity_offset_are_estimated() -> None:
    est = HeightEstimator(HeightConfig(baro_noise_m=0.15), LANDMARK_ALT_M)
    _fly(est, accel=True, accel_bias_m_s2=0.2)
    # A +0.2 m/s^2 down bias is -0.2 m/s^2 on the up-acceleration input.
    assert float(est.kf.x[4, 0]) == pytest.approx(-0.2, abs=0.05)
    assert est.accel_aided


def test_falls_back_to_the_unaided_model_when_accel_stops() -> None:
    est = HeightEstimator(HeightConfig(baro_noise_m=0.15), LANDMARK_ALT_M)
    est.update_vertical_accel(0, -GRAVITY_M_S2)
    est.update_baro(BaroSample(0, altitude_pressure_pa(LANDMARK_ALT_M + 5.0), 20.0))
    est.update_takeoff(0)  # not configured: no reference
    assert est.estimate(0) is None
    est.update_gnss(GnssReport(0, 3, 0.8, 1.0, 12, 26.0, 119.0, LANDMARK_ALT_M + 5.0))
    est.update_baro(BaroSample(40_000_000, altitude_pressure_pa(LANDMARK_ALT_M + 5.0), 20.0))
    assert est.accel_aided
    est.update_baro(BaroSample(500_000_000, altitude_pressure_pa(LANDMARK_ALT_M + 5.0), 20.0))
    assert not est.accel_aided
    # A huge held acceleration is integrated for at most accel_timeout_s.
    est2 = HeightEstimator(HeightConfig(accel_timeout_s=0.1), LANDMARK_ALT_M)
    est2.update_baro(BaroSample(0, altitude_pressure_pa(LANDMARK_ALT_M + 5.0), 20.0))
    est2.update_gnss(GnssReport(0, 3, 0.8, 1.0, 12, 26.0, 119.0, LANDMARK_ALT_M + 5.0))
    est2.update_vertical_accel(0, -GRAVITY_M_S2 - 10.0)  # 10 m/s^2 up, then silence
    out = est2.estimate(2 * _NS)
    assert out is not None
    # 0.5 * 10 * 0.1^2 = 0.05 m, then 1 m/s for 1.9 s: 1.95 m; unlimited it would be 20 m.
    assert out.height_above_landmark_m - 5.0 == pytest.approx(1.95, abs=0.05)


def test_estimate_before_the_last_step_steps_back_along_the_velocity() -> None:
    est = HeightEstimator(HeightConfig(baro_noise_m=0.15), LANDMARK_ALT_M)
    rng = np.random.default_rng(3)
    for k in range(3000):
        t = k / 200.0
        h = 5.0 + max(0.0, t - 5.0) * 1.0
        a_up = 0.0
        if 5.0 <= t < 5.005:
            a_up = 200.0  # the 1 m/s step, as one IMU sample
        est.update_vertical_accel(round(t * _NS), -a_up - GRAVITY_M_S2 + rng.normal(0.0, 0.05))
        if k % 4 == 0:
            est.update_baro(BaroSample(round(t * _NS), altitude_pressure_pa(LANDMARK_ALT_M + h), 20.0))
            if k % 40 == 0:
                est.update_gnss(GnssReport(round(t * _NS), 3, 0.8, 1.0, 12, 26.0, 119.0, LANDMARK_ALT_M + h))
    now_ns = round(2996 / 200.0 * _NS)
    now = est.estimate(now_ns)
    past = est.estimate(now_ns - 60_000_000)
    assert now is not None
    assert past is not None
    assert past.t_ns == now_ns - 60_000_000
    assert now.height_above_landmark_m - past.height_above_landmark_m == pytest.approx(0.06, abs=0.01)
    assert past.sigma_m >= now.sigma_m * 0.99

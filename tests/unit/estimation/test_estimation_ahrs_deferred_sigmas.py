"""The AHRS's sigmas, made only when a frame reads them, are those of their own sample's state."""

from __future__ import annotations

import datetime as dt
import itertools
import math

import numpy as np
import pytest

from pbvs_companion.config.estimation import AttitudeConfig
from pbvs_companion.estimation.ahrs import AhrsEstimator
from pbvs_companion.estimation.attitude_history import AttitudeHistory, DeferredSigmas
from pbvs_companion.model.declination import magnetic_field_ned_ut
from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.sim.fixtures import ImuSimConfig, ImuSimulator

LAT, LON = 26.054807, 119.198058
FIELD_NED_UT = magnetic_field_ned_ut(LAT, LON, dt.date(2026, 1, 1))


def _turning(t_s: float) -> np.ndarray:
    """A gimbal panning 20 deg/s at 40 deg of tilt, rocking a few degrees: the hard-iron fit
    solves every 100 samples and its covariance shrinks as the turn spreads the field."""
    return camera_to_ned(
        math.radians(3.0) * math.sin(1.3 * t_s),
        math.radians(40.0 + 8.0 * math.sin(0.7 * t_s)),
        math.radians(20.0) * t_s,
    )


def test_every_samples_deferred_sigmas_equal_the_sigmas_of_its_state_when_pushed() -> None:
    """Sigmas taken from the estimator's state just after each sample (what was pushed before)
    against the history's, resolved seconds later, after hard-iron solves, the FC's accelerations
    and a gap that re-acquired the attitude: equal to the bit."""
    sim = ImuSimulator(ImuSimConfig(mag_field_ned_ut=FIELD_NED_UT, gyro_bias_rad_s=(0.004, -0.003, 0.002)), _turning)
    est = AhrsEstimator(AttitudeConfig(history_s=30.0), 0.05)
    rate = sim.config.rate_hz
    at_push: dict[int, tuple[float, float, float]] = {}
    for i in range(round(11.5 * rate)):
        t_s = i / rate
        if 6.0 <= t_s < 6.3:
            continue  # a frozen stream: the attitude re-acquires, with its settling sigmas
        sample = sim.sample(t_s)
        if i % 20 == 0:
            est.set_external_acceleration(sample.t_ns, (0.3, -0.2, 0.1))
        if est.absorb(sample):
            at_push[sample.t_ns] = est._sigmas()
    assert est.reacquisitions == 1
    assert est.hard_iron is not None
    assert est.hard_iron.sigma_known
    assert len(at_push) > 800
    history = est.history
    resolved = {t_ns: raw[1] for t_ns in at_push if (raw := history.raw_attitude_at(t_ns)) is not None}
    # The history forgot everything before the gap: what it holds is the re-acquired attitude's.
    assert len(resolved) > 300
    # At a sample's own time the history reads the larger of it and the next sample, per axis.
    times = sorted(resolved)
    expected = {t: tuple(map(max, at_push[t], at_push[n])) for t, n in itertools.pairwise(times)}
    expected[times[-1]] = at_push[times[-1]]
    assert expected == resolved
    # Their spread says the state moved under them (the settling decays, the fit narrows).
    azimuth = [s[1] for s in resolved.values()]
    assert max(azimuth) > 1.5 * min(azimuth)
    latest = est.latest
    assert latest is not None
    assert (latest.sigma_tilt_rad, latest.sigma_azimuth_rad, latest.sigma_roll_rad) == at_push[max(at_push)]


def test_a_deferred_sigma_is_resolved_once_and_only_when_read() -> None:
    calls: list[int] = []

    def resolve(k: int) -> tuple[float, float, float]:
        calls.append(k)
        return (0.01 * k, 0.02 * k, 0.03 * k)

    history = AttitudeHistory(span_s=10.0)
    R = camera_to_ned(0.0, 0.5, 1.0)
    for k in range(1, 6):
        history.push(k * 5_000_000, R, DeferredSigmas(resolve, k))
    assert calls == []
    raw = history.raw_attitude_at(12_500_000)  # between samples 2 and 3: the larger of each axis
    assert raw is not None
    assert raw[1] == pytest.approx((0.03, 0.06, 0.09))
    assert calls == [2, 3]
    history.raw_attitude_at(11_000_000)
    assert calls == [2, 3]  # kept from the first read
    history.push(30_000_000, R, (0.5, 0.6, 0.7))  # a plain triple beside deferred ones
    raw = history.raw_attitude_at(27_500_000)
    assert raw is not None
    assert raw[1] == pytest.approx((0.5, 0.6, 0.7))
    assert calls == [2, 3, 5]

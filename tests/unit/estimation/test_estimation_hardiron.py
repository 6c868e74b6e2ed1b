"""The in-flight hard-iron fit: the offset found as the gimbal turns, its prior kept until then, its sigma."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.estimation.hardiron import InflightHardIron
from pbvs_companion.model.rotation import camera_to_ned


@settings(max_examples=15, deadline=None)
@given(
    offset_dir=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
        lambda v: np.linalg.norm(v) > 0.1
    ),
    seed=st.integers(0, 1000),
)
def test_the_inflight_hard_iron_fit_finds_the_offset_that_turns_the_heading(offset_dir, seed):
    # A gimbal turning about the vertical over half a circle at 50-70 deg of tilt, a 45 uT field
    # at 40 deg inclination, 1 % hard iron in the camera frame, 0.5 % white noise per axis.
    offset = np.asarray(offset_dir) / np.linalg.norm(offset_dir) * 0.45
    fit = _half_turn(InflightHardIron(), offset, seed)
    assert fit.ready
    # What moves the heading is the offset's part across the vertical: that part must be found.
    R_mid = camera_to_ned(0.0, math.radians(60.0), math.pi / 2.0)
    err_ned = R_mid @ (fit.offset_ut - offset)
    # 0.2 % of the field (up to 1 % before the fit); the worst seen is an offset along the optical
    # axis, which the tilt's small swing leaves partly to the prior: 0.07 uT.
    assert math.hypot(err_ned[0], err_ned[1]) < 0.1


def test_the_inflight_hard_iron_fit_keeps_its_prior_until_the_gimbal_turns():
    # A camera that never turns: the sphere's centre is not observed, so the fit must leave the
    # field as it is and say that its azimuth sigma is still the prior's.
    rng = np.random.default_rng(3)
    field = np.array([34.5, 0.0, 28.9])
    fit = InflightHardIron()
    for _ in range(5000):
        fit.add(field + np.array([0.3, -0.2, 0.1]) + rng.normal(0.0, 0.225, 3))
    assert not fit.ready
    assert np.array_equal(fit.correct(field), field)
    prior_sigma_rad = fit.prior_fraction * float(np.linalg.norm(field)) / 34.5
    sigma_rad = fit.azimuth_sigma_rad(np.array([0.0, 1.0, 0.0]), 34.5)
    assert sigma_rad == pytest.approx(prior_sigma_rad, rel=0.02)
    assert InflightHardIron().azimuth_sigma_rad(np.array([0.0, 1.0, 0.0]), 34.5) == 0.0  # no samples yet


def _half_turn(fit: InflightHardIron, offset_ut: Sequence[float], seed: int) -> InflightHardIron:
    """``fit`` fed a half turn about the vertical at 50-70 deg of tilt, with this hard iron."""
    rng = np.random.default_rng(seed)
    field_ned = 45.0 * np.array([math.cos(math.radians(40.0)), 0.0, math.sin(math.radians(40.0))])
    for k in range(4000):
        R_nc = camera_to_ned(0.0, math.radians(60.0 + 10.0 * math.sin(k / 300.0)), math.pi * k / 4000.0)
        fit.add(R_nc.T @ field_ned + np.asarray(offset_ut) + rng.normal(0.0, 0.225, 3))
    return fit


def test_the_inflight_hard_iron_fit_refuses_a_centre_far_beyond_its_prior():
    # 5 % of the field left after calibration is not the residual the prior describes (0.6 % per
    # axis) but a calibration gone wrong: the fit must not steer the heading with it.
    field_ned = 45.0 * np.array([math.cos(math.radians(40.0)), 0.0, math.sin(math.radians(40.0))])
    fit = _half_turn(InflightHardIron(), (1.6, -1.2, 0.9), seed=5)
    assert not fit.ready
    assert np.array_equal(fit.correct(field_ned), field_ned)
    # The same turn with the prior widened to match is fitted.
    wide = _half_turn(InflightHardIron(prior_fraction=0.03), (1.6, -1.2, 0.9), seed=5)
    assert wide.ready
    np.testing.assert_allclose(wide.offset_ut[:2], (1.6, -1.2), atol=0.15)


def _turning_fit(seed: int, turn_rad: float, samples: int = 4000) -> tuple[InflightHardIron, np.ndarray, np.ndarray]:
    """The fit after the gimbal turned ``turn_rad`` about the vertical at 50-70 deg of tilt."""
    rng = np.random.default_rng(seed)
    field_ned = 45.0 * np.array([math.cos(math.radians(40.0)), 0.0, math.sin(math.radians(40.0))])
    direction = rng.normal(size=3)
    offset = direction / np.linalg.norm(direction) * 0.45
    fit = InflightHardIron()
    R_nc = np.eye(3)
    for k in range(samples):
        R_nc = camera_to_ned(0.0, math.radians(60.0 + 10.0 * math.sin(k / 300.0)), turn_rad * k / samples)
        fit.add(R_nc.T @ field_ned + offset + rng.normal(0.0, 0.225, 3))
    return fit, offset, R_nc


def _azimuth_error_and_sigma(fit: InflightHardIron, offset: np.ndarray, R_nc: np.ndarray) -> tuple[float, float]:
    east_c = R_nc.T @ np.array([0.0, 1.0, 0.0])  # declination 0: magnetic east is east
    horizontal_ut = 45.0 * math.cos(math.radians(40.0))
    return float(east_c @ (fit.offset_ut - offset)) / horizontal_ut, fit.azimuth_sigma_rad(east_c, horizontal_ut)


@pytest.mark.parametrize("turn_rad", [math.radians(20.0), math.radians(60.0), math.pi])
def test_the_hard_iron_fits_azimuth_sigma_is_its_error_over_flights(turn_rad):
    # The fit's covariance, seen as the azimuth 1-sigma at the last heading, against the error
    # the fitted offset actually leaves there, over 40 flights: after a small turn (the fit mostly
    # its prior) as after a half circle.
    ratios = []
    for seed in range(40):
        fit, offset, R_nc = _turning_fit(seed, turn_rad)
        assert fit.ready
        error, sigma = _azimuth_error_and_sigma(fit, offset, R_nc)
        assert sigma > 0.0
        ratios.append(error / sigma)
    rms = math.sqrt(float(np.mean(np.square(ratios))))
    assert 0.6 < rms < 1.5, rms


def test_the_hard_iron_fits_azimuth_sigma_shrinks_as_the_gimbal_turns_more():
    sigma = {
        turn: [_azimuth_error_and_sigma(*_turning_fit(seed, turn))[1] for seed in range(5)]
        for turn in (math.radians(20.0), math.pi)
    }
    full = [_azimuth_error_and_sigma(*_turning_fit(seed, 2.0 * math.pi, samples=8000))[1] for seed in range(5)]
    assert max(full) < min(sigma[math.pi])
    assert max(sigma[math.pi]) < min(sigma[math.radians(20.0)])
    horizontal_ut = 45.0 * math.cos(math.radians(40.0))
    assert max(sigma[math.radians(20.0)]) < InflightHardIron().prior_fraction * 45.0 / horizontal_ut

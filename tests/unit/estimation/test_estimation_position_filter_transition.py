"""The position filter's transition, built from floats, is the block-by-block numpy one to the bit."""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.estimation.position_filter import _kf_predict, _kf_update, _transition


def _blocks(n: int, dt_s: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """The constant-velocity model as the filter first wrote it, block by block."""
    F = np.eye(2 * n)
    F[:n, n:] = dt_s * np.eye(n)
    Q = np.zeros((2 * n, 2 * n))
    Q[:n, :n] = q * dt_s**3 / 3.0 * np.eye(n)
    Q[:n, n:] = Q[n:, :n] = q * dt_s**2 / 2.0 * np.eye(n)
    Q[n:, n:] = q * dt_s * np.eye(n)
    return F, Q


@settings(max_examples=25, deadline=None)
@given(st.sampled_from([2, 3]), st.floats(0.0, 30.0), st.floats(0.0, 100.0))
def test_the_transition_equals_the_block_form(n: int, dt_s: float, q: float) -> None:
    F, Q = _transition(n, dt_s, q)
    F_ref, Q_ref = _blocks(n, dt_s, q)
    assert F.shape == Q.shape == (2 * n, 2 * n)
    assert F.dtype == Q.dtype == np.float64
    np.testing.assert_array_equal(F, F_ref)
    np.testing.assert_array_equal(Q, Q_ref)


def _random_spd(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(0.0, 1.0, (n, n))
    return A @ A.T + n * np.eye(n)


@settings(max_examples=15, deadline=None)
@given(st.sampled_from([2, 3]), st.integers(0, 2**32 - 1), st.booleans())
def test_the_filters_predict_and_update_are_filterpys_to_the_bit(n: int, seed: int, velocity: bool) -> None:
    """The same state through filterpy's KalmanFilter and through the filter's own predict and
    Joseph update (which skip filterpy's copies): equal state, covariance and gain."""
    rng = np.random.default_rng(seed)
    theirs, ours = KalmanFilter(dim_x=2 * n, dim_z=n), KalmanFilter(dim_x=2 * n, dim_z=n)
    H_position = np.hstack([np.eye(n), np.zeros((n, n))])
    H_velocity = np.hstack([np.zeros((n, n)), np.eye(n)])
    x, P = rng.normal(0.0, 5.0, (2 * n, 1)), _random_spd(rng, 2 * n)
    for kf in (theirs, ours):
        kf.x, kf.P, kf.H = x.copy(), P.copy(), H_position
    F, Q = _transition(n, float(rng.uniform(0.0, 0.5)), float(rng.uniform(0.0, 2.0)))
    z, R = rng.normal(0.0, 5.0, (n, 1)), _random_spd(rng, n)
    theirs.predict(F=F, Q=Q)
    _kf_predict(ours, F, Q)
    if velocity:
        theirs.update(z, R=R, H=H_velocity)
        _kf_update(ours, z, R, H_velocity)
    else:
        theirs.update(z, R=R)
        _kf_update(ours, z, R, ours.H)
    for name in ("x", "P", "K", "y", "S"):
        np.testing.assert_array_equal(getattr(ours, name), getattr(theirs, name), err_msg=name)

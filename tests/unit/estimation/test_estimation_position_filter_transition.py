"""The position filter's transition, built from floats, is the block-by-block numpy one to the bit."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.estimation.position_filter import _transition


def _blocks(n: int, dt_s: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """The constant-velocity model as the filter first wrote it, block by block."""
    F = np.eye(2 * n)
    F[:n, n:] = dt_s * np.eye(n)
    Q = np.zeros((2 * n, 2 * n))
    Q[:n, :n] = q * dt_s**3 / 3.0 * np.eye(n)
    Q[:n, n:] = Q[n:, :n] = q * dt_s**2 / 2.0 * np.eye(n)
    Q[n:, n:] = q * dt_s * np.eye(n)
    return F, Q


@settings(max_examples=200, deadline=None)
@given(st.sampled_from([2, 3]), st.floats(0.0, 30.0), st.floats(0.0, 100.0))
def test_the_transition_equals_the_block_form(n: int, dt_s: float, q: float) -> None:
    F, Q = _transition(n, dt_s, q)
    F_ref, Q_ref = _blocks(n, dt_s, q)
    assert F.shape == Q.shape == (2 * n, 2 * n)
    assert F.dtype == Q.dtype == np.float64
    np.testing.assert_array_equal(F, F_ref)
    np.testing.assert_array_equal(Q, Q_ref)

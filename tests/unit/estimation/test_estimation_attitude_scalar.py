"""The IMU-sample path's scalar arithmetic equals the numpy formulas it replaced (to round-off)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.config.estimation import HeightConfig
from pbvs_companion.estimation import quaternion as quat
from pbvs_companion.estimation.hardiron import InflightHardIron
from pbvs_companion.estimation.height import HeightEstimator
from pbvs_companion.estimation.specific_force import SpecificForceIntegral
from pbvs_companion.messages import BaroSample
from pbvs_companion.model import vec3 as tuples
from pbvs_companion.model.rotation import camera_to_ned

angles = st.floats(-math.pi, math.pi)
vec3 = st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3)


def _rows(R: np.ndarray) -> quat.Mat3T:
    return tuple(tuple(r) for r in R.tolist())  # type: ignore[return-value]


@settings(max_examples=80, deadline=None)
@given(angles, st.floats(0.0, math.pi), angles, vec3, angles, st.floats(0.0, math.pi), angles)
def test_matrix_and_quaternion_tuples_equal_the_numpy_forms(
    roll: float, tilt: float, azimuth: float, v: list[float], r2: float, t2: float, a2: float
) -> None:
    R = camera_to_ned(roll, tilt, azimuth)
    B = camera_to_ned(r2, t2, a2)
    rows = _rows(R)
    np.testing.assert_allclose(tuples.mat_vec(rows, tuple(v)), R @ v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tuples.mat_t_vec(rows, tuple(v)), R.T @ v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tuples.mat_mat(rows, _rows(B)), R @ B, rtol=0, atol=1e-12)
    q = quat.from_matrix(R)
    np.testing.assert_allclose(quat.from_rows(rows), q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(quat.matrix_rows(tuple(q)), quat.to_matrix(q), rtol=0, atol=1e-12)
    rv = np.array(v) * 0.05
    np.testing.assert_allclose(
        quat.rotation_vector_tuple(*rv.tolist()), quat.from_rotation_vector(rv), rtol=0, atol=1e-12
    )
    raw = np.concatenate([q * 3.0, [0.0]])[:4]
    np.testing.assert_allclose(quat.normalized_tuple(*raw.tolist()), quat.normalize(raw), rtol=0, atol=1e-12)


def _numpy_sums(samples: np.ndarray) -> tuple[np.ndarray, ...]:
    """The hard-iron fit's sums as the per-sample numpy code added them (np.outer per sample)."""
    N, r, sum_m, sum_u, sum_uu = np.zeros((4, 4)), np.zeros(4), np.zeros(3), np.zeros(3), np.zeros((3, 3))
    for m in samples:
        norm_sq = float(m @ m)
        a = np.array([2.0 * m[0], 2.0 * m[1], 2.0 * m[2], 1.0])
        N += np.outer(a, a)
        r += a * norm_sq
        sum_m += m
        u = m / math.sqrt(norm_sq)
        sum_u += u
        sum_uu += np.outer(u, u)
    return N, r, sum_m, sum_u, sum_uu


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 350))
def test_the_hard_iron_sums_added_in_batches_equal_the_per_sample_sums(seed: int, n: int) -> None:
    samples = np.random.default_rng(seed).normal(0.0, 30.0, (n, 3))
    fit = InflightHardIron(min_samples=10**9)  # no solve: the sums alone
    for m in samples:
        fit.add(tuple(m))
    fit._accumulate()
    for got, expected in zip((fit._N, fit._r, fit._sum_m, fit._sum_u, fit._sum_uu), _numpy_sums(samples), strict=True):
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * float(np.abs(expected).max()))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.05, 0.6), st.floats(0.0, 0.5))
def test_the_specific_force_mean_equals_the_numpy_integral(seed: int, span_s: float, t0_s: float) -> None:
    rng = np.random.default_rng(seed)
    forces = rng.normal(0.0, 10.0, (280, 3))  # 1.4 s, past the longest span read
    integral = SpecificForceIntegral(span_s=1.5)
    c = np.zeros(3)
    history = []
    for k, f in enumerate(forces):
        t_ns = (k + 1) * 5_000_000
        integral.push(t_ns, tuple(f), 0.005)
        c = c + f * 0.005
        history.append((t_ns, c))
    t0_ns, t1_ns = round((0.2 + t0_s) * 1e9), round((0.2 + t0_s + span_s) * 1e9)
    ts = np.array([t for t, _ in history], dtype=float)
    cs = np.array([v for _, v in history])
    c0 = np.array([np.interp(t0_ns, ts, cs[:, i]) for i in range(3)])
    c1 = np.array([np.interp(t1_ns, ts, cs[:, i]) for i in range(3)])
    expected = (c1 - c0) / ((t1_ns - t0_ns) * 1e-9)
    for _ in range(2):  # computed, then from its cache
        np.testing.assert_allclose(integral.mean(t0_ns, t1_ns), expected, rtol=1e-12, atol=1e-10)


@settings(max_examples=80, deadline=None)
@given(angles, st.floats(0.0, math.pi), angles, vec3, st.floats(0.0, 1.0))
def test_the_tuple_slerp_equals_the_numpy_slerp(
    roll: float, tilt: float, azimuth: float, v: list[float], f: float
) -> None:
    p = quat.from_matrix(camera_to_ned(roll, tilt, azimuth))
    # A small turn (the history's neighbours, 5 ms apart) and an arbitrary one.
    for scale in (1e-4, 0.05):
        q = quat.multiply(p, quat.from_rotation_vector(np.array(v) * scale))
        np.testing.assert_allclose(quat.slerp_tuple(tuple(p), tuple(q), f), quat.slerp(p, q, f), rtol=0, atol=1e-12)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 400), st.booleans())
def test_the_height_estimate_in_floats_equals_the_transition_matrices(seed: int, ahead_ms: int, aided: bool) -> None:
    rng = np.random.default_rng(seed)
    height = HeightEstimator(HeightConfig(), 0.0)
    t_ns = 1_000_000_000
    for k in range(40):
        t_ns += 5_000_000
        if aided:
            height.update_vertical_accel(t_ns, -9.80665 + float(rng.normal(0.0, 0.3)))
        if k % 4 == 0:
            height.update_baro(BaroSample(t_ns, 101000.0 + float(rng.normal(0.0, 5.0)), 25.0))
    height.referenced = True  # the test's own reference: the filter's state as it stands
    assert height.t_ns is not None
    assert height._integral is not None
    t_at = height.t_ns + ahead_ms * 1_000_000
    integral = height._integral.copy()
    integral.advance(t_at, height._accel_up_m_s2, height._held_until_ns())
    F, B, Q = height._transition(t_at, integral)  # the numpy formula the estimate used to evaluate
    x, P = height.kf.x.ravel(), height.kf.P
    got = height.estimate(t_at)
    assert got is not None
    var = float(F[0] @ P @ F[0] + Q[0, 0])
    independent = float(F[0] @ height._P_ind @ F[0]) + float(Q[0, 0])
    assert got.height_above_landmark_m == pytest.approx(float(F[0] @ x + B[0, 0]), rel=1e-12, abs=1e-12)
    assert got.sigma_m == pytest.approx(math.sqrt(max(0.0, var)), rel=1e-12)
    assert got.sigma_independent_m == pytest.approx(math.sqrt(max(0.0, independent)), rel=1e-12)
    assert got.tilt_coupling_m_per_rad == pytest.approx(float(F[0] @ height._tilt_s), rel=1e-12, abs=1e-15)

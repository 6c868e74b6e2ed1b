"""Quaternion algebra and slerp (pure numpy, scipy is not a dependency)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.estimation import quaternion as quat
from pbvs_companion.model.rotation import camera_to_ned, rot_x, rot_z, skew

angles = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(angles, st.floats(min_value=0.0, max_value=math.pi), angles)
def test_matrix_round_trip(roll: float, tilt: float, azimuth: float) -> None:
    R = camera_to_ned(roll, tilt, azimuth)
    q = quat.from_matrix(R)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    np.testing.assert_allclose(quat.to_matrix(q), R, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(angles, angles, angles, angles)
def test_product_matches_matrix_product(a: float, b: float, c: float, d: float) -> None:
    Ra = camera_to_ned(a, abs(b), c)
    Rb = rot_x(d) @ rot_z(a)
    q = quat.multiply(quat.from_matrix(Ra), quat.from_matrix(Rb))
    np.testing.assert_allclose(quat.to_matrix(q), Ra @ Rb, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.floats(min_value=-3.0, max_value=3.0), st.floats(min_value=0.0, max_value=1.0))
def test_slerp_turns_at_constant_rate_about_one_axis(angle: float, fraction: float) -> None:
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    p = quat.from_rotation_vector(np.array([0.1, 0.2, -0.3]))
    step = quat.from_rotation_vector(axis * angle)
    q = quat.multiply(p, step)
    mid = quat.slerp(p, q, fraction)
    expected = quat.multiply(p, quat.from_rotation_vector(axis * angle * fraction))
    assert quat.angle_between(mid, expected) < 1e-7


def test_slerp_takes_the_short_way_round() -> None:
    p = quat.from_rotation_vector(np.array([0.0, 0.0, math.radians(170.0)]))
    q = quat.from_rotation_vector(np.array([0.0, 0.0, math.radians(-170.0)]))
    mid = quat.slerp(p, q, 0.5)
    # The short way through 180 deg, not the long way through 0 deg.
    assert math.degrees(quat.angle_between(mid, quat.from_rotation_vector(np.array([0.0, 0.0, math.pi])))) < 1e-6


def test_rotation_vector_round_trip() -> None:
    rv = np.array([0.4, -1.1, 2.0])
    np.testing.assert_allclose(quat.to_rotation_vector(quat.from_rotation_vector(rv)), rv, atol=1e-12)


@settings(max_examples=60)
@given(st.tuples(*(st.floats(-3.0, 3.0) for _ in range(3))))
def test_a_rotation_vector_is_rodrigues_rotation(rv: tuple[float, float, float]) -> None:
    v = np.array(rv)
    angle = float(np.linalg.norm(v))
    K = skew(v / angle) if angle > 0 else np.zeros((3, 3))
    R = np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K
    np.testing.assert_allclose(quat.to_matrix(quat.from_rotation_vector(v)), R, atol=1e-12)


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("angle_deg", [179.0, 180.0, -120.0, 30.0])
def test_from_matrix_takes_every_branch_of_shepperds_method(axis: int, angle_deg: float) -> None:
    # Near a half turn the trace is negative: the largest diagonal element picks the branch.
    rv = np.zeros(3)
    rv[axis] = math.radians(angle_deg)
    R = quat.to_matrix(quat.from_rotation_vector(rv))
    q = quat.from_matrix(R)
    assert q[0] >= 0.0
    assert float(np.linalg.norm(q)) == pytest.approx(1.0)
    np.testing.assert_allclose(quat.to_matrix(q), R, atol=1e-12)

"""The servo tick's scalar arithmetic equals the numpy formulas it replaced (to round-off)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.control import servo
from pbvs_companion.messages import JointAngles
from pbvs_companion.model.rotation import camera_in_body, camera_to_ned
from pbvs_companion.model.vec3 import rows as vec3_rows
from pbvs_companion.sim.servo_runs import DEFAULT_INTRINSICS

K = DEFAULT_INTRINSICS
angles = st.floats(-math.pi, math.pi)
pixels = st.floats(-1500.0, 1500.0)


@settings(max_examples=80, deadline=None)
@given(angles, angles, angles)
def test_camera_in_body_rows_equal_the_matrix(yaw: float, pitch: float, roll: float) -> None:
    np.testing.assert_allclose(
        servo._camera_in_body_rows(yaw, pitch, roll), camera_in_body(yaw, pitch, roll), atol=1e-15
    )


@settings(max_examples=80, deadline=None)
@given(pixels, pixels, angles, st.floats(-1.5, 1.5), st.floats(-0.5, 0.5), st.floats(0.0, 200.0))
def test_the_jacobian_and_its_damped_inverse_equal_the_numpy_forms(
    e_u: float, e_v: float, yaw: float, pitch: float, roll: float, damping: float
) -> None:
    joints = JointAngles(0, yaw, pitch, roll)
    J = servo.image_jacobian(e_u, e_v, K, joints)
    R_bc = servo._camera_in_body_rows(yaw, pitch, roll)
    J_scalar = servo._image_jacobian_2x2(e_u, e_v, K.fx_px, K.fy_px, joints, R_bc)
    scale = float(np.abs(J).max())
    np.testing.assert_allclose(np.reshape(J_scalar, (2, 2)), J, rtol=0, atol=1e-12 * scale)
    J_inv = servo.damped_inverse(J, damping)
    if np.linalg.cond(J @ J.T + damping**2 * np.eye(2)) < 1e6:  # round-off grows with the condition
        inv_scalar = np.reshape(servo._damped_inverse_2x2(tuple(J.ravel()), damping), (2, 2))
        np.testing.assert_allclose(inv_scalar, J_inv, rtol=0, atol=1e-12 * float(np.abs(J_inv).max()))


@settings(max_examples=80, deadline=None)
@given(
    pixels,
    pixels,
    angles,
    st.floats(0.0, math.pi / 2),
    angles,
    st.lists(st.floats(-20.0, 20.0), min_size=3, max_size=3),
    # A height of 1e-300 m overflows both forms alike: no camera flies a micrometre off its plane.
    st.floats(-5.0, 100.0).filter(lambda h: h <= 0.0 or h >= 1e-6),
)
def test_translational_image_motion_equals_the_numpy_form(
    e_u: float, e_v: float, roll: float, tilt: float, azimuth: float, velocity: list[float], height_m: float
) -> None:
    R_nc = camera_to_ned(roll, tilt, azimuth)
    expected = servo.translational_image_motion(e_u, e_v, K, R_nc, np.array(velocity), height_m)
    rows = vec3_rows(R_nc)
    got = servo._translational_image_motion(e_u, e_v, K.fx_px, K.fy_px, rows, tuple(velocity), height_m)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9)

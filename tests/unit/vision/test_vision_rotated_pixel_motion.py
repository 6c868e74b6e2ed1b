"""The exposure smear's pixel motion in floats equals the two rotation homographies it replaced."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.vision.template import apply_homography, rotated_pixel_motion_px, rotation_homography

angles = st.floats(-math.pi, math.pi)
tilts = st.floats(0.0, 1.45)  # from nadir to 83 deg: the camera looks at the ground
turns = st.floats(-0.05, 0.05)  # an exposure's turn: 0.05 rad in 5 ms is 570 deg/s


def _replaced(K: np.ndarray, R_mid: np.ndarray, R_start: np.ndarray, R_end: np.ndarray, center) -> tuple:
    p0 = apply_homography(rotation_homography(K, R_mid, R_start), np.array([center]))[0]
    p1 = apply_homography(rotation_homography(K, R_mid, R_end), np.array([center]))[0]
    return float(p1[0] - p0[0]), float(p1[1] - p0[1])


@settings(max_examples=200, deadline=None)
@given(
    angles,
    tilts,
    angles,
    st.tuples(turns, turns, turns),
    st.tuples(turns, turns, turns),
    st.tuples(st.floats(0.0, 1919.0), st.floats(0.0, 1079.0)),
    st.tuples(st.floats(500.0, 3000.0), st.floats(500.0, 3000.0), st.floats(600.0, 1300.0), st.floats(300.0, 800.0)),
)
def test_the_float_form_equals_the_homographies(roll, tilt, azimuth, start, end, center, intrinsics) -> None:
    fx, fy, cx, cy = intrinsics
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    R_mid = camera_to_ned(roll, tilt, azimuth)
    R_start = camera_to_ned(roll + start[0], tilt + start[1], azimuth + start[2])
    R_end = camera_to_ned(roll + end[0], tilt + end[1], azimuth + end[2])
    got = rotated_pixel_motion_px(intrinsics, R_mid, R_start, R_end, center)
    want = _replaced(K, R_mid, R_start, R_end, center)
    # Round-off of pixels of about 1e3 through a few products: far below a thousandth of a pixel.
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-8)


def test_a_pure_pan_moves_the_centre_by_f_tan_of_the_turn() -> None:
    """A yaw about the optical axis's perpendicular: the centre pixel moves by fx tan(turn) in u."""
    fx, fy, cx, cy = 2000.0, 2000.0, 960.0, 540.0
    R_mid = np.eye(3)
    half = 0.01

    def pan(a: float) -> np.ndarray:  # the camera turned about its own y axis (pixels move in u)
        return np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])

    du, dv = rotated_pixel_motion_px((fx, fy, cx, cy), R_mid, pan(-half), pan(half), (cx, cy))
    assert du == pytest.approx(-2.0 * fx * math.tan(half), rel=1e-12)
    assert dv == 0.0


def test_a_point_at_right_angles_to_the_axis_has_no_image() -> None:
    R_mid = np.eye(3)
    quarter = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    du, dv = rotated_pixel_motion_px((1000.0, 1000.0, 500.0, 500.0), R_mid, quarter, R_mid, (500.0, 500.0))
    assert math.isnan(du)
    assert math.isnan(dv)

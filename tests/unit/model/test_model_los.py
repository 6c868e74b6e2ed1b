"""The line-of-sight solve: the paper's special case, its Jacobian and its refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pbvs_companion.errors import GeometryError
from pbvs_companion.model.los import solve_line_of_sight


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, math.radians(85.0)), st.floats(-math.pi, math.pi), st.floats(0.5, 300.0))
def test_matches_paper_s_equals_dh_tan_theta_on_axis(tilt, azimuth, height):
    los = solve_line_of_sight(0.0, tilt, azimuth, height)
    s = height * math.tan(tilt)  # section 2.2.2
    assert los.ground_range_m == pytest.approx(s, rel=1e-12, abs=1e-12)
    # The UAV is on the far side of the landmark from where the camera looks.
    assert los.north_m == pytest.approx(-s * math.cos(azimuth), abs=1e-9)
    assert los.east_m == pytest.approx(-s * math.sin(azimuth), abs=1e-9)
    assert los.down_m == pytest.approx(-height)


def test_roll_does_not_move_an_on_axis_fix():
    a = solve_line_of_sight(0.0, 1.0, 0.4, 5.0)
    b = solve_line_of_sight(0.7, 1.0, 0.4, 5.0)
    assert (a.north_m, a.east_m) == pytest.approx((b.north_m, b.east_m), abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    st.floats(-0.4, 0.4),
    st.floats(0.05, 1.3),
    st.floats(-math.pi, math.pi),
    st.floats(1.0, 100.0),
    st.floats(-0.3, 0.3),
    st.floats(-0.3, 0.3),
)
def test_jacobian_matches_finite_differences(roll, tilt, azimuth, height, x, y):
    params = np.array([roll, tilt, azimuth, height, x, y])

    def ne(p):
        try:
            s = solve_line_of_sight(p[0], p[1], p[2], p[3], normalized_xy=(p[4], p[5]))
        except GeometryError:
            return None
        return np.array([s.north_m, s.east_m])

    base = solve_line_of_sight(roll, tilt, azimuth, height, normalized_xy=(x, y))
    assume(base.ground_range_m < 20.0 * height)  # grazing rays: finite differences mean nothing there
    for k in range(6):
        step = 1e-6 * max(1.0, abs(params[k]))
        hi, lo = params.copy(), params.copy()
        hi[k] += step
        lo[k] -= step
        f_hi, f_lo = ne(hi), ne(lo)
        assume(f_hi is not None and f_lo is not None)
        numeric = (f_hi - f_lo) / (2 * step)
        scale = max(1.0, float(np.abs(numeric).max()))
        assert np.allclose(base.jacobian_ne[:, k], numeric, atol=1e-4 * scale), k


def test_ray_above_horizon_raises():
    with pytest.raises(GeometryError, match="never meets"):
        solve_line_of_sight(0.0, math.radians(80.0), 0.0, 5.0, normalized_xy=(0.0, -0.5))


def test_camera_below_plane_raises():
    with pytest.raises(GeometryError):
        solve_line_of_sight(0.0, 0.5, 0.0, -1.0)

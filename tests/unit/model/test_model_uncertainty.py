"""Linearised covariance against Monte Carlo, and the guide's on-axis error budget."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from pbvs_companion.model.camera import Intrinsics
from pbvs_companion.model.locate import Sigmas, locate
from pbvs_companion.model.los import solve_line_of_sight
from pbvs_companion.model.uncertainty import horizontal_accuracy_m, ne_covariance

INTRINSICS = Intrinsics(2058.9, 2058.9, 959.5, 539.5)


@pytest.mark.parametrize(
    ("tilt_deg", "azimuth_deg", "height_m", "pixel"),
    [(30.0, 10.0, 5.0, None), (70.0, 200.0, 5.0, (1000.0, 600.0)), (77.0, -45.0, 3.5, (900.0, 500.0))],
)
def test_linearised_sigma_matches_monte_carlo_within_10_percent(tilt_deg, azimuth_deg, height_m, pixel):
    sig = Sigmas(
        tilt_rad=math.radians(0.3),
        azimuth_rad=math.radians(0.7),
        roll_rad=math.radians(0.5),
        height_m=0.1,
        pixel_px=1.0,
    )
    tilt, az = math.radians(tilt_deg), math.radians(azimuth_deg)
    fix = locate(0.0, 0.0, 0.0, height_m, tilt, az, pixel_px=pixel, intrinsics=INTRINSICS, sigmas=sig)
    rng = np.random.default_rng(7)
    n = 20000
    samples = np.empty((n, 2))
    u0, v0 = pixel if pixel is not None else (INTRINSICS.cx_px, INTRINSICS.cy_px)
    for i in range(n):
        s = locate(
            0.0,
            0.0,
            0.0,
            height_m + rng.normal(0.0, sig.height_m),
            tilt + rng.normal(0.0, sig.tilt_rad),
            az + rng.normal(0.0, sig.azimuth_rad),
            roll_rad=rng.normal(0.0, sig.roll_rad),
            pixel_px=(u0 + rng.normal(0.0, 1.0), v0 + rng.normal(0.0, 1.0)),
            intrinsics=INTRINSICS,
        )
        samples[i] = (s.north_m, s.east_m)
    mc_cov = np.cov(samples.T)
    lin = fix.cov_ne_m2
    # Compare the 1-sigma along the principal axes and the total accuracy.
    for direction in np.linalg.eigh(lin)[1].T:
        lin_sigma = math.sqrt(direction @ lin @ direction)
        mc_sigma = math.sqrt(direction @ mc_cov @ direction)
        assert lin_sigma == pytest.approx(mc_sigma, rel=0.10)
    assert horizontal_accuracy_m(lin) == pytest.approx(horizontal_accuracy_m(mc_cov), rel=0.10)


def test_on_axis_budget_is_the_guides_formula():
    """ds = dH sec^2(theta) dtheta + tan(theta) d(dH) along the view, s dpsi across it."""
    tilt, height = math.radians(77.0), 3.5
    d_tilt, d_psi, d_h = math.radians(1.0), math.radians(0.5), 0.2
    los = solve_line_of_sight(0.0, tilt, 0.0, height)  # looking north: along = north, across = east
    cov = ne_covariance(los.jacobian_ne, sigma_tilt_rad=d_tilt, sigma_azimuth_rad=d_psi, sigma_height_m=d_h)
    s = height * math.tan(tilt)
    along = math.hypot(height / math.cos(tilt) ** 2 * d_tilt, math.tan(tilt) * d_h)
    assert math.sqrt(cov[0, 0]) == pytest.approx(along, rel=1e-9)
    assert math.sqrt(cov[1, 1]) == pytest.approx(s * d_psi, rel=1e-9)
    # 1 deg of tilt at 15 m range and 3.5 m height is about 1.2 m of range (GUIDE section 2).
    assert height / math.cos(tilt) ** 2 * d_tilt == pytest.approx(1.2, abs=0.1)


def test_accuracy_grows_as_the_view_gets_shallower():
    sig = Sigmas(tilt_rad=math.radians(0.3), azimuth_rad=math.radians(0.7), height_m=0.1)
    acc = [
        horizontal_accuracy_m(locate(0.0, 0.0, 0.0, 5.0, math.radians(t), 0.3, sigmas=sig).cov_ne_m2)
        for t in (10.0, 40.0, 60.0, 75.0, 85.0)
    ]
    assert all(b > a for a, b in itertools.pairwise(acc))


@pytest.mark.parametrize("tilt_deg", [30.0, 58.0, 67.0])
def test_a_height_from_ranges_cancels_most_of_the_tilts_radial_error(tilt_deg):
    # On the axis: radial ds = h sec^2(theta) dtheta + tan(theta) dh. A height measured along the
    # ray (range r, h = r cos(theta) with the attitude's theta) moves by dh = -h tan(theta) dtheta,
    # so together ds = h dtheta: the coupled covariance must say so.
    tilt, height_m, sigma_tilt = math.radians(tilt_deg), 5.0, math.radians(0.12)
    coupled = Sigmas(tilt_rad=sigma_tilt, height_per_tilt_m_rad=-height_m * math.tan(tilt))
    alone = Sigmas(tilt_rad=sigma_tilt)
    fix = locate(0.0, 0.0, 0.0, height_m, tilt, 0.0, sigmas=coupled)
    plain = locate(0.0, 0.0, 0.0, height_m, tilt, 0.0, sigmas=alone)
    assert fix.cov_ne_m2 is not None
    assert plain.cov_ne_m2 is not None
    assert math.sqrt(fix.cov_ne_m2[0, 0]) == pytest.approx(height_m * sigma_tilt, rel=1e-6)
    assert math.sqrt(plain.cov_ne_m2[0, 0]) == pytest.approx(height_m * sigma_tilt / math.cos(tilt) ** 2, rel=1e-6)


@pytest.mark.parametrize(("tilt_deg", "azimuth_deg"), [(30.0, 10.0), (70.0, 200.0), (77.0, -45.0)])
def test_the_slow_part_of_a_fix_is_its_azimuth_and_height_share(tilt_deg, azimuth_deg):
    tilt, az = math.radians(tilt_deg), math.radians(azimuth_deg)
    slow_only = Sigmas(azimuth_rad=math.radians(0.4), height_m=0.1)
    fix = locate(26.05, 119.2, 10.0, 5.0, tilt, az, sigmas=slow_only)
    assert fix.slow_ne_m is not None
    assert fix.cov_ne_m2 is not None
    np.testing.assert_allclose(fix.slow_ne_m @ fix.slow_ne_m.T, fix.cov_ne_m2, rtol=1e-9, atol=1e-15)
    # An azimuth error moves the fix across the line of sight, a height error along it (on axis).
    across, along = fix.slow_ne_m[:, 0], fix.slow_ne_m[:, 1]
    assert abs(across @ along) < 1e-9 * np.linalg.norm(across) * np.linalg.norm(along)
    assert np.linalg.norm(along) == pytest.approx(math.tan(tilt) * 0.1, rel=1e-6)
    # With every input uncertain the rest of the covariance (tilt, roll, pixel) stays positive.
    everything = Sigmas(
        tilt_rad=math.radians(0.3), azimuth_rad=math.radians(0.4), roll_rad=0.01, height_m=0.1, pixel_px=1.0
    )
    full = locate(26.05, 119.2, 10.0, 5.0, tilt, az, pixel_px=(1000.0, 600.0), intrinsics=INTRINSICS, sigmas=everything)
    assert full.slow_ne_m is not None
    assert full.cov_ne_m2 is not None
    assert np.linalg.eigvalsh(full.cov_ne_m2 - full.slow_ne_m @ full.slow_ne_m.T)[0] > 0.0


def test_the_tilts_slow_part_is_its_column_with_the_heights_share_and_never_more_than_the_tilt():
    tilt, az = math.radians(65.0), math.radians(30.0)
    coupling = -12.0  # m of height error per rad of tilt error (a height from landmark ranges)
    sigmas = Sigmas(tilt_rad=math.radians(0.2), tilt_slow_rad=math.radians(0.2), height_per_tilt_m_rad=coupling)
    fix = locate(26.05, 119.2, 10.0, 5.0, tilt, az, sigmas=sigmas)
    assert fix.slow_ne_m is not None
    assert fix.slow_ne_m.shape == (2, 3)
    assert fix.cov_ne_m2 is not None
    np.testing.assert_allclose(fix.slow_ne_m @ fix.slow_ne_m.T, fix.cov_ne_m2, rtol=1e-9, atol=1e-15)
    J = solve_line_of_sight(0.0, tilt, az, 5.0).jacobian_ne
    expected = (J[:, 1] + J[:, 3] * coupling) * math.radians(0.2)
    np.testing.assert_allclose(np.abs(fix.slow_ne_m[:, 2]), np.abs(expected), rtol=1e-3)
    # A slow share claimed above the tilt's whole sigma is capped at it.
    more = locate(26.05, 119.2, 10.0, 5.0, tilt, az, sigmas=Sigmas(tilt_rad=math.radians(0.2), tilt_slow_rad=1.0))
    assert more.slow_ne_m is not None
    assert more.cov_ne_m2 is not None
    np.testing.assert_allclose(more.slow_ne_m @ more.slow_ne_m.T, more.cov_ne_m2, rtol=1e-9, atol=1e-15)

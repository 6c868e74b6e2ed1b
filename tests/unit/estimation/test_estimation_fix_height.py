"""Per-frame fix at the exposure-time attitude, and the height filter over a GNSS outage."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.config.estimation import HeightConfig
from pbvs_companion.estimation.attitude_history import AttitudeHistory
from pbvs_companion.estimation.fix import compute_fix
from pbvs_companion.estimation.height import HeightEstimator
from pbvs_companion.messages import Detection, HeightEstimate
from pbvs_companion.model.geodesy import local_ne_m
from pbvs_companion.model.rotation import camera_in_body
from pbvs_companion.sim.fixtures import BaroSimConfig, BaroSimulator, height_outage_run
from pbvs_companion.sim.servo_runs import DEFAULT_INTRINSICS, pointing_joints, true_pixel

LANDMARK = (26.054807, 119.198058, 10.0)


def test_fix_uses_the_attitude_at_exposure_and_recovers_the_uav() -> None:
    p_uav = np.array([-9.0, 6.0, -3.5])  # NED relative to the landmark
    joints = np.array(pointing_joints(p_uav)) + np.array([0.01, -0.015, 0.0])
    history = AttitudeHistory(2.0)
    # The camera turns quickly; only the exposure-time attitude matches the pixel.
    for k in range(100):
        t_ns = k * 5_000_000
        history.push(t_ns, camera_in_body(joints[0] + 0.5 * (k - 50) * 0.005, joints[1], 0.0), (1e-3, 2e-3, 1e-3))
    t_exp = 50 * 5_000_000 + 2_500_000
    R_exp = history.rotation_at(t_exp)
    assert R_exp is not None
    px = true_pixel(p_uav, joints + np.array([0.5 * 0.5 * 0.005, 0.0, 0.0]), DEFAULT_INTRINSICS)
    det = Detection(t_exp, px, (), 3, 1.0, "aruco")
    fix = compute_fix(det, history, HeightEstimate(t_exp, 3.5, 0.1), DEFAULT_INTRINSICS, LANDMARK, landmark_id=3)
    assert fix is not None
    north, east = local_ne_m(LANDMARK[0], LANDMARK[1], fix.lat_deg, fix.lon_deg)
    assert (north, east) == pytest.approx((-9.0, 6.0), abs=0.02)
    assert fix.alt_m == pytest.approx(13.5, abs=1e-6)
    cov = np.array(fix.cov_ne_m2).reshape(2, 2)
    assert np.all(np.linalg.eigvalsh(cov) > 0.0)
    assert fix.sigma_alt_m == pytest.approx(0.1)
    assert (
        compute_fix(
            Detection(10**12, px, (), 3, 1.0, "aruco"),
            history,
            HeightEstimate(0, 3.5, 0.1),
            DEFAULT_INTRINSICS,
            LANDMARK,
        )
        is None
    )


def test_height_referenced_by_takeoff_elevation() -> None:
    est = HeightEstimator(HeightConfig(reference="takeoff", takeoff_elevation_m=8.0), landmark_alt_m=10.0)
    baro = BaroSimulator(BaroSimConfig(qnh_pa=100_900.0, drift_m_per_s=0.0, noise_m=0.05))
    est.update_baro(baro.sample(0.0, 8.0))
    assert est.estimate(0) is None  # not referenced yet
    est.update_takeoff(0)
    for k in range(1, 500):
        est.update_baro(baro.sample(k * 0.04, 8.0 + min(k * 0.04, 10.0)))
    out = est.estimate(round(499 * 0.04e9))
    assert out is not None
    assert out.height_above_landmark_m == pytest.approx(-2.0 + 10.0, abs=0.4)


@pytest.mark.parametrize(("seed", "drift"), [(0, "linear"), (1, "random_walk")])
def test_height_over_a_10_minute_outage_with_pnp(seed: int, drift: str) -> None:
    """The issue's target: 0.5 m / 10 min baro drift, PnP fused, |error| <= 0.15 m over 10 min.

    The scenario (see height_outage_run) is the paper-field baro (0.15 m white at 50 Hz), PnP at
    10 Hz (2% of range) and the gimbal IMU's vertical specific force with bias, vibration and
    AHRS tilt error; tools/estimation_targets.py --height-only measures more seeds and cases.
    """
    run = height_outage_run(outage_s=600.0, pnp=True, seed=seed, drift=drift)
    assert run.t_s[-1] - run.t_s[0] >= 599.9
    assert run.max_m <= 0.15
    assert run.rms_m <= 0.05
    # The reported sigma is honest: mean NEES near 1, and about 95% of errors within 2 sigma.
    assert 0.5 <= run.mean_nees <= 1.6
    assert run.within_2_sigma >= 0.9


def _ranged_height(tilt_error_rad: float, ray_angle_rad: float, sigma_tilt_rad: float):
    """A hovering camera 5 m above the landmark plane: baro at 25 Hz, ranges at 10 Hz along a ray
    whose down-cosine the attitude gets wrong by ``tilt_error_rad``. The estimate after 20 s."""
    height_m = 5.0
    est = HeightEstimator(HeightConfig(reference="takeoff", takeoff_elevation_m=10.0 + height_m), landmark_alt_m=10.0)
    sim = BaroSimulator(BaroSimConfig(qnh_pa=101_325.0, drift_m_per_s=0.0, noise_m=0.0))
    range_m = height_m / math.cos(ray_angle_rad)
    est.update_baro(sim.sample(0.0, 10.0 + height_m))
    est.update_takeoff(0)  # referenced once at the start (as if by GNSS), then the baro walks
    for k in range(1, 500):
        t_s = k * 0.04
        est.update_baro(sim.sample(t_s, 10.0 + height_m))
        if k % 4 == 0:
            est.update_pnp_range(
                round(t_s * 1e9),
                range_m,
                0.005 * range_m,
                math.cos(ray_angle_rad + tilt_error_rad),
                sigma_tilt_rad=sigma_tilt_rad,
            )
    out = est.estimate(round(499 * 0.04e9))
    assert out is not None
    return out, height_m


@settings(max_examples=10, deadline=None)
@given(ray_deg=st.floats(30.0, 70.0), tilt_error_deg=st.floats(-0.3, 0.3), sigma_tilt_deg=st.floats(0.05, 0.5))
def test_the_heights_tilt_coupling_is_how_a_tilt_error_moves_it(ray_deg, tilt_error_deg, sigma_tilt_deg):
    # The consider analysis must predict the height's response to a tilt error held over the
    # filter's memory: the same inputs with and without the error differ by coupling * error.
    ray, err, sigma = math.radians(ray_deg), math.radians(tilt_error_deg), math.radians(sigma_tilt_deg)
    with_error, _ = _ranged_height(err, ray, sigma)
    without, height_m = _ranged_height(0.0, ray, sigma)
    assert without.height_above_landmark_m == pytest.approx(height_m, abs=1e-3)
    moved = with_error.height_above_landmark_m - without.height_above_landmark_m
    assert moved == pytest.approx(without.tilt_coupling_m_per_rad * err, rel=0.1, abs=2e-4)
    # Ranges outweigh the barometer's bias walk here: close to -h tan(phi), the fully ranged value.
    assert -1.02 * height_m * math.tan(ray) <= without.tilt_coupling_m_per_rad < -0.5 * height_m * math.tan(ray)
    assert without.sigma_independent_m is not None
    assert without.sigma_independent_m < without.sigma_m


def test_without_ranges_the_height_has_no_tilt_coupling() -> None:
    est = HeightEstimator(HeightConfig(reference="takeoff", takeoff_elevation_m=8.0), landmark_alt_m=10.0)
    baro = BaroSimulator(BaroSimConfig(qnh_pa=100_900.0, drift_m_per_s=0.0, noise_m=0.05))
    est.update_baro(baro.sample(0.0, 8.0))
    est.update_takeoff(0)
    for k in range(1, 200):
        est.update_baro(baro.sample(k * 0.04, 8.0))
    out = est.estimate(round(199 * 0.04e9) + 20_000_000)
    assert out is not None
    assert out.tilt_coupling_m_per_rad == 0.0
    assert out.sigma_independent_m == pytest.approx(out.sigma_m, rel=1e-9)


def test_the_fix_counts_a_ranged_heights_tilt_error_once() -> None:
    p_uav = np.array([-9.0, 6.0, -3.5])
    joints = pointing_joints(p_uav)
    history = AttitudeHistory(2.0)
    for k in range(10):
        history.push(k * 5_000_000, camera_in_body(joints[0], joints[1], 0.0), (2e-3, 8e-3, 5e-3))
    det = Detection(20_000_000, true_pixel(p_uav, np.array(joints), DEFAULT_INTRINSICS), (), 3, 1.0, "aruco")
    tan_tilt = math.hypot(9.0, 6.0) / 3.5
    plain = compute_fix(det, history, HeightEstimate(20_000_000, 3.5, 0.05), DEFAULT_INTRINSICS, LANDMARK)
    split = HeightEstimate(20_000_000, 3.5, 0.05, sigma_independent_m=0.01, tilt_coupling_m_per_rad=-3.5 * tan_tilt)
    coupled = compute_fix(det, history, split, DEFAULT_INTRINSICS, LANDMARK)
    assert plain is not None
    assert coupled is not None
    assert coupled.sigma_alt_m == plain.sigma_alt_m == 0.05
    assert np.trace(np.reshape(coupled.cov_ne_m2, (2, 2))) < 0.5 * np.trace(np.reshape(plain.cov_ne_m2, (2, 2)))


def test_the_fix_carries_the_attitudes_tilt_error_as_slow() -> None:
    # The AHRS's tilt error wanders over seconds: the fix's slow part must carry it (column 2), so
    # that the position filter does not average it away. With no pixel, azimuth or height error
    # and no roll sigma, the slow part is then the whole covariance.
    p_uav = np.array([-9.0, 6.0, -3.5])
    joints = pointing_joints(p_uav)
    history = AttitudeHistory(2.0)
    for k in range(10):
        history.push(k * 5_000_000, camera_in_body(joints[0], joints[1], 0.0), (2e-3, 0.0, 0.0))
    det = Detection(20_000_000, true_pixel(p_uav, np.array(joints), DEFAULT_INTRINSICS), (), 3, 1.0, "aruco")
    fix = compute_fix(
        det, history, HeightEstimate(20_000_000, 3.5, 0.0), DEFAULT_INTRINSICS, LANDMARK, sigma_pixel_px=0.0
    )
    assert fix is not None
    assert fix.slow_ne_m is not None
    assert len(fix.slow_ne_m) == 6
    slow = np.reshape(fix.slow_ne_m, (2, 3))
    np.testing.assert_allclose(slow[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(slow @ slow.T, np.reshape(fix.cov_ne_m2, (2, 2)), rtol=1e-6, atol=1e-12)
    # Along the line of sight: d(range)/d(tilt) = h / cos^2(tilt), 3.5 m * (1 + tan^2) per rad.
    tan_tilt = math.hypot(9.0, 6.0) / 3.5
    assert float(np.linalg.norm(slow[:, 2])) == pytest.approx(3.5 * (1.0 + tan_tilt**2) * 2e-3, rel=0.02)


def test_a_rolling_shutter_fix_takes_the_attitude_at_the_landmark_row() -> None:
    # The camera yaws at 0.5 rad/s; the board's centre sits 400 rows below the middle of a frame
    # read out over 20 ms, so it was exposed 7.4 ms after the stamp (3.7 mrad, 0.04 m at 11 m).
    p_uav = np.array([-9.0, 6.0, -3.5])
    joints = np.array(pointing_joints(p_uav)) + np.array([0.0, 0.2, 0.0])
    rate_rad_s, readout_s, rows = 0.5, 0.02, 2 * DEFAULT_INTRINSICS.cy_px + 1
    history = AttitudeHistory(2.0)
    for k in range(100):
        t_ns = k * 5_000_000
        history.push(
            t_ns, camera_in_body(joints[0] + rate_rad_s * (t_ns - 250_000_000) / 1e9, joints[1], 0.0), (1e-3,) * 3
        )
    t_stamp = 250_000_000
    row_t = t_stamp
    for _ in range(4):  # the row's instant and the pixel it puts the board at
        turned = joints + np.array([rate_rad_s * (row_t - t_stamp) / 1e9, 0.0, 0.0])
        px = true_pixel(p_uav, turned, DEFAULT_INTRINSICS)
        row_t = t_stamp + round((px[1] / rows - 0.5) * readout_s * 1e9)
    assert px[1] - DEFAULT_INTRINSICS.cy_px > 300.0
    det = Detection(t_stamp, px, (), 3, 1.0, "aruco")
    height = HeightEstimate(t_stamp, 3.5, 0.1)
    errors = {}
    for name, shutter in (("global", None), ("rolling", (readout_s, rows))):
        fix = compute_fix(det, history, height, DEFAULT_INTRINSICS, LANDMARK, rolling_shutter=shutter)
        assert fix is not None
        errors[name] = math.dist(local_ne_m(LANDMARK[0], LANDMARK[1], fix.lat_deg, fix.lon_deg), (-9.0, 6.0))
    assert errors["rolling"] < 0.005
    assert errors["global"] > 0.03


def _washed_flight(wash_sigma: float) -> tuple[float, float, float]:
    """Hover and 2-m/s legs in turn with the barometer 0.2 m high per m/s, board ranges for the
    first 24 s: (height error, its 1-sigma) at the end of the fast leg after them, wash found."""
    from pbvs_companion.messages import BaroSample
    from pbvs_companion.model.atmosphere import altitude_pressure_pa

    rng = np.random.default_rng(5)
    est = HeightEstimator(HeightConfig(baro_wash_sigma_m_per_m_s=wash_sigma), landmark_alt_m=10.0)
    true_h = 6.0
    for k in range(32 * 25):  # 25 Hz
        t_ns = k * 40_000_000
        t_s = t_ns / 1e9
        speed = 2.0 if int(t_s // 8) % 2 else 0.0
        baro_h = true_h + 0.2 * speed + rng.normal(0.0, 0.15)
        est.update_baro(BaroSample(t_ns, altitude_pressure_pa(10.0 + baro_h), 20.0), speed)
        if t_s < 24.0 and k % 3 == 0:
            est.update_pnp_range(t_ns, true_h + rng.normal(0.0, 0.03), 0.03, 1.0)
    estimate = est.estimate(32 * 10**9)
    assert estimate is not None
    return estimate.height_above_landmark_m - true_h, estimate.sigma_m, float(est.kf.x[5, 0])


def test_the_propellers_wash_is_estimated_and_carried_through_a_leg_without_ranges() -> None:
    error, sigma, wash = _washed_flight(0.3)
    assert wash == pytest.approx(0.2, abs=0.02)
    assert abs(error) < 1.5 * sigma
    # Without the wash in the model the bias comes back with the leg, at more than twice the sigma.
    error_without, sigma_without, wash = _washed_flight(0.0)
    assert wash == 0.0
    assert abs(error_without) > 0.2
    assert abs(error_without) > 2.0 * sigma_without


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_the_filters_predict_and_update_are_filterpys(seed: int) -> None:
    """The height filter's own predict and Joseph update against filterpy's (still the position
    filter's): the same state and covariance for a random prior, transition and measurement."""
    from filterpy.kalman import KalmanFilter

    from pbvs_companion.estimation.height import _KalmanState

    rng = np.random.default_rng(seed)
    L = rng.normal(size=(6, 6))
    P, Q = L @ L.T + 0.1 * np.eye(6), np.diag(rng.uniform(0.0, 0.1, 6))
    x, F, B = rng.normal(size=(6, 1)), np.eye(6) + 0.3 * rng.normal(size=(6, 6)), rng.normal(size=(6, 1))
    H, z, R = rng.normal(size=6), float(rng.normal()), float(rng.uniform(0.01, 2.0))
    ours = _KalmanState()
    ours.x, ours.P = x.copy(), P.copy()
    theirs = KalmanFilter(dim_x=6, dim_z=1)
    theirs.x, theirs.P = x.copy(), P.copy()
    ours.predict(F, B, Q)
    theirs.predict(u=np.array([[1.0]]), B=B, F=F, Q=Q)
    A = ours.update(z, H, R)
    theirs.update(np.array([[z]]), R=np.array([[R]]), H=H.reshape(1, 6))
    np.testing.assert_allclose(ours.x, theirs.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ours.P, theirs.P, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ours.K, theirs.K, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(A, np.eye(6) - theirs.K @ H.reshape(1, 6), rtol=1e-9, atol=1e-12)


def test_with_the_wash_modelled_a_sample_at_an_unknown_speed_teaches_nothing() -> None:
    """No FC velocity (it is held while its GNSS is suspect): the sample's wash is unknown, and
    taken at speed 0 it would move the bias by it. Without the wash in the model it is taken."""
    from pbvs_companion.messages import BaroSample
    from pbvs_companion.model.atmosphere import altitude_pressure_pa

    def flown(wash_sigma: float) -> HeightEstimator:
        est = HeightEstimator(HeightConfig(baro_wash_sigma_m_per_m_s=wash_sigma), landmark_alt_m=10.0)
        for k in range(200):
            est.update_baro(BaroSample(k * 20_000_000, altitude_pressure_pa(15.0), 20.0), 0.0)
        est.update_pnp_range(200 * 20_000_000, 5.0, 0.02, 1.0)
        return est

    for wash_sigma, moved in ((0.3, False), (0.0, True)):
        est = flown(wash_sigma)
        before = est.kf.x.copy()
        for k in range(201, 251):  # 2 m/s, reading 0.4 m high: unknown speed
            est.update_baro(BaroSample(k * 20_000_000, altitude_pressure_pa(15.4), 20.0), None)
        assert (abs(float(est.kf.x[2, 0] - before[2, 0])) > 0.05) is moved
    assert est.kf.P[0, 0] > 0.0

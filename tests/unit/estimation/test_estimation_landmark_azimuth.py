"""The landmark's attitude: the pose of a surveyed board gives the camera's azimuth (and tilt)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.estimation.landmark_azimuth import (
    exp_rotation,
    measure_landmark_attitude,
    rotation_vector,
)
from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.sim.render import ArucoLandmark, ChessboardLandmark, landmark_points_ned

K = np.array([[1400.0, 0.0, 960.0], [0.0, 1400.0, 540.0], [0.0, 0.0, 1.0]])
DIST = np.zeros(5)


def _project(R_nc, cam_ned, pts_ned):
    pc = (pts_ned - cam_ned) @ R_nc  # rows: R_cn (p - C)
    uv = pc[:, :2] / pc[:, 2:3]
    return uv * K[0, 0] + K[:2, 2]


def _looking_at_board(range_m, height_m, bearing_rad, roll_rad):
    """R_nc and the camera position for a camera at ``range_m`` from the board, aimed at its centre."""
    cam = np.array([-range_m * math.cos(bearing_rad), -range_m * math.sin(bearing_rad), -height_m])
    tilt = math.atan2(range_m, height_m)
    return camera_to_ned(roll_rad, tilt, bearing_rad), cam


def _measure(corners, R_prior, *, width, height, yaw, symmetry, prior_sigma=0.0175, sigma_px=0.3):
    return measure_landmark_attitude(
        np.asarray(corners),
        0,
        width_m=width,
        height_m=height,
        yaw_rad=yaw,
        symmetry=symmetry,
        camera_matrix=K,
        distortion=DIST,
        R_prior=R_prior,
        prior_azimuth_sigma_rad=prior_sigma,
        corner_sigma_px=sigma_px,
        max_normal_deg=10.0,
    )


@settings(max_examples=80, deadline=None)
@given(
    yaw_deg=st.floats(-180.0, 180.0),
    bearing_deg=st.floats(-180.0, 180.0),
    range_m=st.floats(0.0, 12.0),
    height_m=st.floats(3.0, 10.0),
    roll_deg=st.floats(-30.0, 30.0),
)
def test_aruco_pose_gives_the_true_attitude_in_the_simulators_frame(yaw_deg, bearing_deg, range_m, height_m, roll_deg):
    marker = ArucoLandmark(0, 1.0, yaw_rad=math.radians(yaw_deg))
    R_nc, cam = _looking_at_board(range_m, height_m, math.radians(bearing_deg), math.radians(roll_deg))
    corners = _project(R_nc, cam, landmark_points_ned(marker)[1:])
    # A prior 5 degrees off in azimuth: the id fixes the orientation, the prior only the vertical.
    prior = exp_rotation(np.array([0.0, 0.0, math.radians(5.0)])) @ R_nc
    m = _measure(corners, prior, width=1.0, height=1.0, yaw=math.radians(yaw_deg), symmetry=1)
    assert m is not None
    assert np.degrees(np.linalg.norm(rotation_vector(m.R_nc @ R_nc.T))) < 1e-3  # SQPNP face-on: 2e-4


@settings(max_examples=60, deadline=None)
@given(yaw_deg=st.floats(-180.0, 180.0), bearing_deg=st.floats(-180.0, 180.0), prior_error_deg=st.floats(-25.0, 25.0))
def test_chessboard_twin_is_resolved_by_the_prior(yaw_deg, bearing_deg, prior_error_deg):
    board = ChessboardLandmark(9, 7, 0.1, yaw_rad=math.radians(yaw_deg))
    R_nc, cam = _looking_at_board(8.0, 5.0, math.radians(bearing_deg), 0.0)
    pts = landmark_points_ned(board)[1:]
    # The detector's order: clockwise in the image from the corner nearest its top-left.
    from pbvs_companion.vision.lattice import order_image_corners

    corners = order_image_corners(_project(R_nc, cam, pts))
    prior = exp_rotation(np.array([0.0, 0.0, math.radians(prior_error_deg)])) @ R_nc
    m = _measure(corners, prior, width=0.9, height=0.7, yaw=math.radians(yaw_deg), symmetry=2)
    assert m is not None
    assert np.degrees(np.linalg.norm(rotation_vector(m.R_nc @ R_nc.T))) < 1e-3


def test_unresolvable_twin_gives_no_measurement():
    R_nc, cam = _looking_at_board(8.0, 5.0, 0.3, 0.0)
    corners = _project(R_nc, cam, landmark_points_ned(ChessboardLandmark(9, 7, 0.1))[1:])
    # 3 sigma of 40 degrees spans the 90 degrees to the board's 180-degree twin.
    assert _measure(corners, R_nc, width=0.9, height=0.7, yaw=0.0, symmetry=2, prior_sigma=math.radians(40)) is None
    assert _measure(corners, R_nc, width=0.9, height=0.7, yaw=0.0, symmetry=2, prior_sigma=math.radians(20)) is not None


@pytest.mark.parametrize("range_m", [2.0, 10.0])
def test_pose_covariance_matches_the_scatter_of_noisy_corners(range_m):
    rng = np.random.default_rng(3)
    marker = ArucoLandmark(0, 0.9)
    R_nc, cam = _looking_at_board(range_m, 5.0, 0.7, 0.2)
    clean = _project(R_nc, cam, landmark_points_ned(marker)[1:])
    errors, covs = [], []
    for _ in range(300):
        noisy = clean + rng.normal(0.0, 0.5, clean.shape)
        m = _measure(noisy, R_nc, width=0.9, height=0.9, yaw=0.0, symmetry=1, sigma_px=0.5)
        assert m is not None
        errors.append(rotation_vector(m.R_nc @ R_nc.T))
        covs.append(m.covariance_ned)
    e = np.array(errors)
    cov = np.mean(covs, axis=0)
    nees = np.mean([x @ np.linalg.solve(cov, x) for x in e])
    assert 2.2 < nees < 4.0  # 3 dof
    # The turn about the vertical is the precise one.
    az_var = np.var(e[:, 2])
    assert az_var == pytest.approx(cov[2, 2], rel=0.3)
    assert math.sqrt(cov[2, 2]) < math.sqrt(min(cov[0, 0], cov[1, 1]))


def _noisy(R_true, cov, rng, t_ns):
    from pbvs_companion.estimation.landmark_azimuth import LandmarkAttitude

    v = rng.multivariate_normal(np.zeros(3), cov)
    return LandmarkAttitude(t_ns, exp_rotation(v) @ R_true, cov, 0.2)


@pytest.mark.parametrize("fuse_tilt", [True, False])
def test_filter_removes_a_magnetometer_bias_and_says_how_well(make_landmark_filter, fuse_tilt):
    rng = np.random.default_rng(1)
    f = make_landmark_filter(fuse_tilt=fuse_tilt)
    cov = np.diag(np.radians([0.5, 0.5, 0.05]) ** 2)
    bias = exp_rotation(np.radians([0.0, 0.0, 3.0]))  # the AHRS's azimuth 3 degrees off
    errors, sigmas = [], []
    survey = np.radians([0.0, 0.0, 0.0])
    for k in range(300):
        t = k * 33_000_000
        R_true = camera_to_ned(0.1 * math.sin(k / 20), 1.0 + 0.1 * math.cos(k / 30), 0.02 * k)
        R_ahrs = bias.T @ R_true
        assert f.update(_noisy(R_true, cov, rng, t), R_ahrs, math.radians(0.2), math.radians(0.5), survey) or k < 3
        R = f.corrected(R_ahrs)
        if k > 30:
            # The turn about the vertical (the camera's azimuth psi also takes a share of a sideways tilt).
            errors.append(rotation_vector(R @ R_true.T)[2])
            sigmas.append(f.sigmas(R, (0.003, 0.009, 0.005))[1])
    rms = math.sqrt(np.mean(np.square(errors)))
    assert rms < math.radians(0.05)
    assert 0.5 < rms / np.mean(sigmas) < 1.5


def test_out_of_view_the_sigma_grows_back_to_the_ahrs_and_a_wild_pose_is_refused(make_landmark_filter):
    rng = np.random.default_rng(2)
    f = make_landmark_filter()
    cov = np.diag(np.radians([0.5, 0.5, 0.05]) ** 2)
    R_true = camera_to_ned(0.0, 1.0, 0.5)
    ahrs = (math.radians(0.2), math.radians(2.0), math.radians(0.3))
    for k in range(60):
        f.update(_noisy(R_true, cov, rng, k * 33_000_000), R_true, ahrs[0], ahrs[1], np.zeros(3))
    in_view = f.sigmas(R_true, ahrs)[1]
    assert in_view < math.radians(0.05)
    wild = _noisy(exp_rotation(np.radians([0.0, 0.0, 20.0])) @ R_true, cov, rng, 2 * 10**9)
    assert not f.update(wild, R_true, ahrs[0], ahrs[1], np.zeros(3))
    f.predict(600 * 10**9, ahrs[0], ahrs[1])  # ten minutes out of view
    # The AHRS's own again, beside what is left of the camera's alignment (a still camera cannot
    # tell it from the AHRS's error: at most its 1-degree prior).
    assert ahrs[1] <= f.sigmas(R_true, ahrs)[1] <= math.hypot(ahrs[1], math.radians(1.0))


def test_out_of_view_the_sigma_covers_the_ahrs_error_the_views_measured(make_landmark_filter):
    # An AHRS 3 deg off in azimuth (the motors' field) that claims 0.5 deg: out of view the
    # correction gives way to it, and the sigma must cover what it then gives back.
    rng = np.random.default_rng(3)
    f = make_landmark_filter()
    cov = np.diag(np.radians([0.5, 0.5, 0.05]) ** 2)
    bias = exp_rotation(np.radians([0.0, 0.0, 3.0]))
    R_true = camera_to_ned(0.0, 1.0, 0.5)
    R_ahrs = bias.T @ R_true
    ahrs = (math.radians(0.2), math.radians(0.5), math.radians(0.3))
    for k in range(60):
        f.update(_noisy(R_true, cov, rng, k * 33_000_000), R_ahrs, ahrs[0], ahrs[1], np.zeros(3))
    for gap_s in (10.0, 30.0, 120.0):
        f.predict(2 * 10**9 + round(gap_s * 1e9), ahrs[0], ahrs[1])
        R = f.corrected(R_ahrs)
        error = abs(rotation_vector(R @ R_true.T)[2])
        assert error < 2.0 * f.sigmas(R, ahrs)[1], gap_s


def test_the_surveys_yaw_error_is_carried_not_averaged(make_landmark_filter):
    rng = np.random.default_rng(4)
    f = make_landmark_filter()
    cov = np.diag(np.radians([0.5, 0.5, 0.05]) ** 2)
    R_true = camera_to_ned(0.0, 1.0, 0.5)
    for k in range(200):
        f.update(_noisy(R_true, cov, rng, k * 33_000_000), R_true, 0.003, 0.01, np.radians([0.2, 0.2, 0.3]))
    assert f.sigmas(R_true, (0.003, 0.01, 0.005))[1] == pytest.approx(math.radians(0.3), rel=0.05)


# --- through the pipeline, as the daemon runs it -------------------------------------------------


def _pipeline_fixes(yaw_deg, *, enabled=True, declination_error_deg=3.0, gnss_trust=None):
    """Fixes of a hovering camera whose AHRS azimuth is ``declination_error_deg`` off (a wrong
    declination stands for any magnetometer bias), looking at an ArUco marker turned by 30 deg."""
    import datetime as dt

    from pbvs_companion.config import parse_config
    from pbvs_companion.daemon.app import intrinsics_from_config, site_declination_rad
    from pbvs_companion.estimation.chain import EstimationPipeline
    from pbvs_companion.messages import Detection, GnssReport
    from pbvs_companion.model.camera import project_point
    from pbvs_companion.model.declination import magnetic_field_ned_ut
    from pbvs_companion.model.geodesy import offset_ne_to_geodetic
    from pbvs_companion.sim.fixtures import BaroSimConfig, BaroSimulator, ImuSimConfig, ImuSimulator

    lat, lon, alt, date = 26.054807, 119.198058, 10.0, dt.date(2026, 1, 1)
    landmark = {"lat_deg": lat, "lon_deg": lon, "alt_m": alt, "marker_id": 3, "size_m": 0.8}
    if yaw_deg is not None:
        landmark["yaw_deg"] = yaw_deg
        landmark["yaw_sigma_deg"] = 0.1
    config = parse_config(
        {
            "version": 1,
            "site": {"landmarks": [landmark], "declination": {"source": "wmm", "date": date.isoformat()}},
            "estimation": {"landmark_attitude": {"enabled": enabled}},
        }
    )
    pipeline = EstimationPipeline(
        config, intrinsics_from_config(config), site_declination_rad(config) + math.radians(declination_error_deg)
    )
    if gnss_trust is not None:
        pipeline.gnss_trusted_for_learning = gnss_trust
    cam = np.array([-8.0, -6.0, -5.0])
    cam_lat, cam_lon = offset_ne_to_geodetic(lat, lon, float(cam[0]), float(cam[1]))
    R_nc = camera_to_ned(0.01, math.atan2(10.0, 5.0) + 0.02, math.atan2(6.0, 8.0) - 0.03)
    imu = ImuSimulator(ImuSimConfig(mag_field_ned_ut=magnetic_field_ned_ut(lat, lon, date)), lambda _t: R_nc)
    baro = BaroSimulator(BaroSimConfig(qnh_pa=101_325.0, drift_m_per_s=0.0, noise_m=0.05))
    marker = ArucoLandmark(3, 0.8, yaw_rad=math.radians(30.0))
    pts = landmark_points_ned(marker)
    pixels = [project_point(R_nc.T @ (p - cam), pipeline.intrinsics) for p in pts]
    errors = []
    for i in range(10 * 200):
        t_s = i / 200
        pipeline.on_imu(imu.sample(t_s))
        if i % 4 == 0:
            pipeline.on_baro(baro.sample(t_s, alt + 5.0))
        if i % 40 == 0:
            report = GnssReport(round(t_s * 1e9), 3, 0.8, 0.02, 14, cam_lat, cam_lon, alt + 5.0)
            pipeline.on_gnss(report, engaged=False)
        if i % 20 == 0 and t_s >= 7.0:
            detection = Detection(round(t_s * 1e9), pixels[0], tuple(pixels[1:]), 3, 1.0, "aruco")
            result = pipeline.on_detection(detection, pipeline.landmark_for(detection))
            if result is not None:
                errors.append(math.hypot(result.fix.north_m - cam[0], result.fix.east_m - cam[1]))
    return errors, pipeline


def test_a_surveyed_marker_removes_the_magnetometers_azimuth_error_from_the_fixes():
    with_yaw, pipeline = _pipeline_fixes(30.0)
    without, _ = _pipeline_fixes(None)
    switched_off, _ = _pipeline_fixes(30.0, enabled=False)
    # 3 degrees at 10 m is 0.52 m sideways.
    assert min(without) > 0.4
    assert min(switched_off) > 0.4
    assert max(with_yaw[5:]) < 0.1
    assert pipeline.counters.landmark_attitude_used >= 25


def test_a_wrongly_surveyed_yaw_moves_the_fixes_by_its_error():
    # The survey says 32 deg where the marker lies at 30: the fixes follow the survey (2 deg at 10 m).
    errors, _ = _pipeline_fixes(32.0, declination_error_deg=0.0)
    assert 0.25 < float(np.median(errors[5:])) < 0.45


def test_the_cameras_misalignment_is_held_out_of_view_as_the_camera_turns(make_landmark_filter):
    rng = np.random.default_rng(6)
    f = make_landmark_filter()
    cov = np.diag(np.radians([0.3, 0.3, 0.03]) ** 2)
    B = exp_rotation(np.radians([1.0, -0.7, 0.5]))  # the camera turned from its IMU

    def attitude(k):
        return camera_to_ned(0.05 * math.sin(k / 17), 1.0 + 0.15 * math.sin(k / 40), 0.01 * k)

    for k in range(900):  # 30 s of views from a circling aircraft
        R_imu = attitude(k)
        f.update(_noisy(R_imu @ B, cov, rng, k * 33_333_333), R_imu, math.radians(0.1), math.radians(0.4), np.zeros(3))
    f.predict(60 * 10**9, math.radians(0.1), math.radians(0.4))  # 30 s out of view, the camera turned on
    R_imu = attitude(1800)
    error_deg = np.degrees(np.linalg.norm(rotation_vector(f.corrected(R_imu) @ (R_imu @ B).T)))
    assert error_deg < 0.3  # 1.3 deg uncorrected
    assert np.degrees(np.linalg.norm(f.b - np.radians([1.0, -0.7, 0.5]))) < 0.2


def test_the_calibration_learns_only_while_the_gnss_is_trusted():
    _, learning = _pipeline_fixes(30.0)
    _, distrusted = _pipeline_fixes(30.0, gnss_trust=lambda report: False)
    entries = learning.calibration.entries()
    assert {"boresight_x_deg", "camera_time_offset_ms", "landmark_3_yaw_deg", "baro_bias_m"} <= set(entries)
    assert entries["landmark_3_yaw_deg"].samples >= 2
    assert distrusted.calibration.entries() == {}
    # The navigation's own landmark attitude needs no GNSS: it runs either way.
    assert distrusted.counters.landmark_attitude_used == learning.counters.landmark_attitude_used > 0


def test_a_rolling_shutters_shear_is_taken_out_with_the_cameras_rate():
    marker = ArucoLandmark(0, 0.9, yaw_rad=0.4)
    R_mid, cam = _looking_at_board(8.0, 5.0, 0.7, 0.1)
    rate_c = np.array([0.5, -1.5, 2.0])  # rad/s in camera axes: the stabilisation jitter
    readout_s = 0.02
    pts = landmark_points_ned(marker)[1:]
    corners = _project(R_mid, cam, pts)
    for _ in range(3):  # each corner from the pose at its own row's time (fixed point)
        rows = corners[:, 1]
        corners = np.array(
            [
                _project(R_mid @ exp_rotation(rate_c * (row / 1080.0 - 0.5) * readout_s), cam, p[None, :])[0]
                for row, p in zip(rows, pts, strict=True)
            ]
        )

    def error_deg(rolling):
        m = measure_landmark_attitude(
            corners, 0, width_m=0.9, height_m=0.9, yaw_rad=0.4, symmetry=1, camera_matrix=K, distortion=DIST,
            R_prior=R_mid, prior_azimuth_sigma_rad=0.02, corner_sigma_px=0.3, max_normal_deg=10.0,
            rolling_shutter=rolling,
        )  # fmt: skip
        assert m is not None
        return float(np.degrees(np.linalg.norm(rotation_vector(m.R_nc @ R_mid.T))))

    assert error_deg(None) > 0.3
    assert error_deg((rate_c, readout_s, 1080.0)) < 0.02


def _read_out_moving(landmark, R_mid, cam, rate_c, velocity_ned, readout_s=0.02):
    """``landmark``'s corners, each from the pose at its own row's time: the camera turning at
    ``rate_c`` (camera axes) and travelling at ``velocity_ned`` over the readout."""
    pts = landmark_points_ned(landmark)[1:]
    corners = _project(R_mid, cam, pts)
    for _ in range(3):  # the row a corner lands on depends on the pose there (fixed point)
        dts = (corners[:, 1] / 1080.0 - 0.5) * readout_s
        corners = np.array(
            [
                _project(R_mid @ exp_rotation(rate_c * dt), cam + velocity_ned * dt, p[None, :])[0]
                for dt, p in zip(dts, pts, strict=True)
            ]
        )
    return corners


def _measure_read_out(corners, R_mid, rate_c, readout_velocity, *, sigma_px=0.3, width=0.9, height=0.7):
    m = measure_landmark_attitude(
        corners, 0, width_m=width, height_m=height, yaw_rad=0.4, symmetry=2, camera_matrix=K, distortion=DIST,
        R_prior=R_mid, prior_azimuth_sigma_rad=0.02, corner_sigma_px=sigma_px, max_normal_deg=10.0,
        rolling_shutter=(rate_c, 0.02, 1080.0), readout_velocity=readout_velocity,
    )  # fmt: skip
    assert m is not None
    return m


def test_the_cameras_travel_over_the_readout_is_taken_out_with_its_velocity():
    """An aircraft flying through the readout shears the board as a turn does; turning the rows back
    leaves that shear in, which the PnP reads as a tilt."""
    board = ChessboardLandmark(cols=9, rows=7, square_m=0.1, yaw_rad=0.4)
    R_mid, cam = _looking_at_board(5.0, 7.0, 0.7, 0.1)
    rate_c, velocity = np.array([0.5, -1.5, 0.3]), np.array([1.5, -1.0, 0.2])
    corners = _read_out_moving(board, R_mid, cam, rate_c, velocity)

    def error_deg(readout_velocity):
        m = _measure_read_out(corners, R_mid, rate_c, readout_velocity)
        return float(np.degrees(np.linalg.norm(rotation_vector(m.R_nc @ R_mid.T))))

    assert error_deg(None) > 0.2
    assert error_deg((R_mid.T @ velocity, 0.1)) < 0.005


def test_the_velocitys_sigma_covers_the_travel_it_leaves():
    """A velocity wrong by its sigma leaves a shear the covariance accounts for; without a velocity
    the aircraft's speed as its sigma covers the travel left in."""
    board = ChessboardLandmark(cols=9, rows=7, square_m=0.1, yaw_rad=0.4)
    R_mid, cam = _looking_at_board(5.0, 7.0, 0.7, 0.1)
    rate_c, velocity = np.array([0.5, -1.5, 0.3]), np.array([1.5, -1.0, 0.2])
    corners = _read_out_moving(board, R_mid, cam, rate_c, velocity)
    rng = np.random.default_rng(5)
    sigma_v = 0.5
    errors, sigmas = [], []
    for _ in range(150):
        wrong = velocity + rng.normal(0.0, sigma_v, 3)
        m = _measure_read_out(corners, R_mid, rate_c, (R_mid.T @ wrong, sigma_v), sigma_px=1e-3)
        errors.append(rotation_vector(m.R_nc @ R_mid.T))
        sigmas.append(np.sqrt(np.diag(m.covariance_ned)))
    scatter, predicted = np.std(errors, axis=0), np.mean(sigmas, axis=0)
    np.testing.assert_allclose(scatter, predicted, rtol=0.25)
    # Told no velocity: the sharp floor alone would not cover the travel left in; 2 m/s does.
    floor = _measure_read_out(corners, R_mid, rate_c, (np.zeros(3), 0.0), sigma_px=0.05)
    told = _measure_read_out(corners, R_mid, rate_c, (np.zeros(3), 2.0), sigma_px=0.05)
    error = rotation_vector(told.R_nc @ R_mid.T)
    assert float(error @ np.linalg.solve(floor.covariance_ned, error)) > 16.0
    assert float(error @ np.linalg.solve(told.covariance_ned, error)) < 9.0


def test_the_corner_sigma_covers_the_detectors_error_on_a_rolling_shutter_frame():
    """The renderer's true corners against the live detector's on a frame read out while the camera
    turns: the corners miss by more than a sharp board's floor, and the moving model covers it."""
    import cv2

    from pbvs_companion.config.estimation import LandmarkAttitudeConfig
    from pbvs_companion.estimation.landmark_azimuth import moving_corner_sigma_px
    from pbvs_companion.sim.render import PAPER_CAMERA, Scene, render_frame
    from pbvs_companion.vision.chessboard import ChessboardDetector

    board = ChessboardLandmark(cols=9, rows=7, square_m=0.1, yaw_rad=0.3)
    scene = Scene(landmarks=(board,), ground_seed=3)
    R_mid, cam = _looking_at_board(5.0, 7.0, 0.9, 0.05)
    rate_c = np.array([1.5, -2.0, 0.0])  # rad/s: the gimbal's jitter, about the camera's x and y
    readout_s = 0.02
    h = PAPER_CAMERA.height_px
    bands = tuple(
        (first, R_mid @ cv2.Rodrigues(rate_c * readout_s * ((first + 15.0) / (h - 1) - 0.5))[0], cam)
        for first in range(0, h, 30)
    )
    errors = []
    for seed in range(3):
        frame = render_frame(
            scene, PAPER_CAMERA, R_mid, cam, np.random.default_rng(seed), noise_sigma=3.0, row_bands=bands
        )
        (found,) = ChessboardDetector((8, 6)).detect(frame.gray, None, 0)
        truth = np.asarray(frame.truths[0].corners_px)
        for u, v in found.corners_px:
            errors.append(np.min(np.linalg.norm(truth - (u, v), axis=1)) / math.sqrt(2.0))  # per axis
    rms_px = float(np.sqrt(np.mean(np.square(errors))))
    config = LandmarkAttitudeConfig(rolling_shutter_ms=readout_s * 1e3)
    sigma_px = moving_corner_sigma_px(config, rate_c, PAPER_CAMERA.fx_px, 0.0)
    assert rms_px > 1.5 * config.corner_sigma_px  # the sharp floor alone would claim too much
    assert rms_px < 1.5 * sigma_px


def test_a_wrong_stamp_through_a_rolling_shutter_moves_the_pose_as_its_sensitivity_says():
    """The correction used the rate at a stamp ``dt`` early: the pose is off by ``-g dt``."""
    marker = ArucoLandmark(0, 0.9, yaw_rad=0.4)
    R_mid, cam = _looking_at_board(8.0, 5.0, 0.7, 0.1)
    accel_c = np.array([30.0, -40.0, 5.0])  # rad/s^2: the jitter's 3-10 Hz
    true_rate_c = np.array([0.5, -1.5, 0.3])
    readout_s, dt_s = 0.02, 0.008
    pts = landmark_points_ned(marker)[1:]
    corners = _project(R_mid, cam, pts)
    for _ in range(3):
        turns = [
            exp_rotation(true_rate_c * u + 0.5 * accel_c * u**2) for u in (corners[:, 1] / 1080.0 - 0.5) * readout_s
        ]
        corners = np.array([_project(R_mid @ T, cam, p[None, :])[0] for T, p in zip(turns, pts, strict=True)])

    def measured(rate_c):
        m = measure_landmark_attitude(
            corners, 0, width_m=0.9, height_m=0.9, yaw_rad=0.4, symmetry=1, camera_matrix=K, distortion=DIST,
            R_prior=R_mid, prior_azimuth_sigma_rad=0.02, corner_sigma_px=0.3, max_normal_deg=10.0,
            rolling_shutter=(rate_c, readout_s, 1080.0), rate_change_cam_rad_s2=accel_c,
        )  # fmt: skip
        assert m is not None
        return m

    right = measured(true_rate_c)
    early = measured(true_rate_c - accel_c * dt_s)  # the rate read dt before the exposure
    error = rotation_vector(early.R_nc @ R_mid.T)
    assert np.degrees(np.linalg.norm(rotation_vector(right.R_nc @ R_mid.T))) < 0.01
    assert np.degrees(np.linalg.norm(error)) > 0.2  # a wrong stamp matters
    predicted = -early.readout_time_sensitivity_ned * dt_s
    assert np.linalg.norm(error - predicted) < 0.1 * np.linalg.norm(error)


def _board_tilted_flight(f, rng, ahrs_tilt_sigma_deg, board_level_deg, *, seconds=10.0):
    """Views at 30 Hz of a board laid ``board_level_deg`` (N, E) off level by an AHRS whose tilt
    error is the Gauss-Markov process the filter assumes (tilt_tau_s); the corrected attitude's
    horizontal error (rad) and its 2x2 covariance after the first 3 s."""
    dt_s, tau_s = 1.0 / 30.0, f.config.tilt_tau_s
    sigma = math.radians(ahrs_tilt_sigma_deg)
    phi = math.exp(-dt_s / tau_s)
    ahrs_error = rng.normal(0.0, sigma, 2)
    board = np.array([*np.radians(board_level_deg), 0.0])
    cov = np.diag(np.radians([0.2, 0.2, 0.02]) ** 2)
    level = math.radians(0.2)
    out = []
    for k in range(round(seconds * 30)):
        ahrs_error = phi * ahrs_error + rng.normal(0.0, sigma * math.sqrt(1.0 - phi**2), 2)
        R_true = camera_to_ned(0.05 * math.sin(k / 25), 1.0 + 0.2 * math.sin(k / 40), 0.5 + 0.01 * k)
        R_ahrs = exp_rotation(-np.array([*ahrs_error, 0.0])) @ R_true
        # The board laid tilted by ``board``: the pose reads the camera tilted the other way.
        seen = _noisy(exp_rotation(-board) @ R_true, cov, rng, round(k * dt_s * 1e9))
        f.update(seen, R_ahrs, sigma, math.radians(0.5), np.array([level, level, 0.0]), board="b")
        if k * dt_s >= 3.0:
            R = f.corrected(R_ahrs)
            out.append((rotation_vector(R @ R_true.T)[:2], f.attitude_covariance(R)[:2, :2]))
    return out


@pytest.mark.parametrize("ahrs_tilt_sigma_deg", [0.05, 1.0])
def test_a_boards_level_is_a_state_so_a_surer_horizon_keeps_what_it_knows(make_landmark_filter, ahrs_tilt_sigma_deg):
    # Boards laid 0.2 deg (1-sigma) off level. A horizon surer than that (a gimbal's, 0.05 deg) must
    # keep its tilt and say so; one worse (1 deg) takes the board's and says the board's sigma.
    rng = np.random.default_rng(11)
    errors, nees = [], []
    for board_level_deg in ((0.25, -0.15), (-0.2, 0.1), (0.1, 0.3)):  # about 1-sigma each
        f = make_landmark_filter()
        for error, P in _board_tilted_flight(f, rng, ahrs_tilt_sigma_deg, board_level_deg, seconds=8.0):
            errors.append(error)
            nees.append(float(error @ np.linalg.solve(P, error)))
    rms_deg = math.degrees(math.sqrt(np.mean(np.square(errors))))
    # A 0.05-deg horizon: 0.08 deg (before: 0.18 deg, the board's); a 1-deg one: the board's 0.26.
    assert rms_deg < (0.12 if ahrs_tilt_sigma_deg < 0.2 else 0.35)
    assert 0.5 < np.mean(nees) < 4.0  # 2 dof


def test_a_level_board_seen_by_a_sure_horizon_is_not_read_as_the_surveys_sigma(make_landmark_filter):
    # The simulator's boards lay level: the tilt's 1-sigma must come down to the horizon's, not
    # stay at the survey's 0.2 deg beside the filter (it was 0.2 deg over a 0.02-deg error).
    f = make_landmark_filter()
    flight = _board_tilted_flight(f, np.random.default_rng(12), 0.05, (0.0, 0.0))
    sigma_deg = math.degrees(math.sqrt(np.mean([np.trace(P) / 2.0 for _, P in flight[-60:]])))
    assert sigma_deg < 0.08
    level = f.board_level_sigma_rad("b")
    assert level is not None
    assert np.all(np.degrees(level) < 0.12)  # the views taught it the board's level

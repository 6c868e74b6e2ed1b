"""Field errors: drawn per run from the seed, zero by default, and each where it belongs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbvs_companion.model.geodesy import local_ne_m
from pbvs_companion.model.rotation import body_to_ned, camera_to_ned, rot_z
from pbvs_companion.sim.field_errors import draw_field_errors, rotation_from_vector
from pbvs_companion.sim.gnss import GnssModel
from pbvs_companion.sim.render import PAPER_CAMERA, ChessboardLandmark, Scene, project_ned, render_frame
from pbvs_companion.sim.scenario import Scenario, daemon_sections, load_scenario, parse_scenario, with_overrides
from pbvs_companion.sim.vehicle import VehicleTruth


def test_defaults_draw_no_error_and_tell_the_daemon_the_truth():
    scenario = Scenario()
    errors = draw_field_errors(scenario)
    assert not np.any(errors.boresight_rad)
    assert not errors.magnetometer_disturbed
    assert not np.any(errors.survey_ned_m)
    assert not np.any(errors.survey_yaw_deg)
    assert errors.focal_error_fraction == 0.0
    assert errors.k1_error == 0.0
    assert errors.baro_error_m(50.0, 2.0) == 0.0
    sections = daemon_sections(scenario)
    lm = sections["site"]["landmarks"][0]
    assert (lm["lat_deg"], lm["lon_deg"], lm["alt_m"]) == (scenario.origin.lat_deg, scenario.origin.lon_deg, 10.0)
    assert sections["camera"]["fx_px"] == scenario.camera.fx_px
    assert sections["camera"]["distortion"] == [0.0] * 5


@pytest.fixture(scope="module")
def field_realistic_draws():
    """field-realistic's errors for seeds 1-200, its boards laid off level at 0.2 deg (drawn once
    for the tests of their sigmas)."""
    base = _laid_off_level(load_scenario("field-realistic"), 0.2)
    return [draw_field_errors(with_overrides(base, seed=s)) for s in range(1, 201)]


def _laid_off_level(scenario, sigma_deg):
    data = scenario.model_dump()
    data["site"]["survey_level_sigma_deg"] = sigma_deg
    return parse_scenario(data)


def test_errors_are_drawn_per_seed_with_their_sigma(field_realistic_draws):
    base = load_scenario("field-realistic")
    draws = field_realistic_draws
    again = draw_field_errors(with_overrides(base, seed=1))
    assert np.array_equal(again.boresight_rad, draws[0].boresight_rad)
    assert not np.array_equal(draws[0].boresight_rad, draws[1].boresight_rad)
    boresight_deg = np.degrees([d.boresight_rad for d in draws])
    assert np.std(boresight_deg) == pytest.approx(0.5, rel=0.12)
    assert np.std([d.focal_error_fraction for d in draws]) == pytest.approx(0.005, rel=0.15)
    assert np.std([d.k1_error for d in draws]) == pytest.approx(0.02, rel=0.15)
    assert np.std([d.survey_yaw_deg[0] for d in draws]) == pytest.approx(0.3, rel=0.15)
    field_ut = np.linalg.norm(draws[0].motor_field_b_ut) / 0.03
    assert 40.0 < field_ut < 60.0  # 3 % of the Earth's field (about 46 uT at the paper's site)


def test_one_source_off_leaves_the_others_drawn_as_before():
    base = load_scenario("field-realistic")
    data = base.model_dump()
    data["camera"]["boresight_sigma_deg"] = 0.0
    off = draw_field_errors(parse_scenario(data))
    on = draw_field_errors(base)
    assert not np.any(off.boresight_rad)
    assert np.array_equal(off.survey_ned_m, on.survey_ned_m)
    assert np.array_equal(off.motor_field_b_ut, on.motor_field_b_ut)


def test_the_daemon_is_told_the_surveyed_landmark_and_the_calibrated_lens():
    scenario = load_scenario("field-realistic")
    errors = draw_field_errors(scenario)
    sections = daemon_sections(scenario)
    lm, origin = sections["site"]["landmarks"][0], scenario.origin
    north, east = local_ne_m(origin.lat_deg, origin.lon_deg, lm["lat_deg"], lm["lon_deg"])
    assert north == pytest.approx(errors.survey_ned_m[0, 0], abs=1e-6)
    assert east == pytest.approx(errors.survey_ned_m[0, 1], abs=1e-6)
    assert lm["alt_m"] == pytest.approx(origin.alt_m - errors.survey_ned_m[0, 2])
    assert sections["camera"]["fx_px"] == pytest.approx(scenario.camera.fx_px * (1.0 + errors.focal_error_fraction))
    assert sections["camera"]["distortion"][0] == pytest.approx(errors.k1_error)
    assert errors.k1_error != 0.0


def test_motor_field_turns_with_the_body_and_grows_with_thrust():
    errors = draw_field_errors(load_scenario("field-realistic"))
    field_n = np.array([35.78, -3.08, 29.89])
    R_nb = body_to_ned(0.0, 0.0, math.radians(30.0))
    R_nc = camera_to_ned(0.0, math.radians(60.0), math.radians(75.0))
    soft = (errors.soft_iron - np.eye(3)) @ (R_nc.T @ field_n)
    hover = errors.mag_error_ut(R_nb, R_nc, np.zeros(3), field_n) - soft
    climb = errors.mag_error_ut(R_nb, R_nc, np.array([0.0, 0.0, -9.80665]), field_n) - soft  # 2 g of thrust
    np.testing.assert_allclose(hover, R_nc.T @ R_nb @ errors.motor_field_b_ut, atol=1e-12)
    np.testing.assert_allclose(climb, 2.0 * hover, rtol=1e-3)


def test_baro_wash_follows_airspeed():
    errors = draw_field_errors(load_scenario("field-realistic"))
    still = errors.baro_error_m(30.0, 0.0)
    assert errors.baro_error_m(30.0, 2.0) - still == pytest.approx(0.4)


def _receiver(model: str, h_acc_m: float = 1.0) -> tuple[GnssModel, VehicleTruth]:
    scenario = parse_scenario(
        {
            "duration_s": 600.0,
            "route": {"start_hover_s": 600.0, "waypoints": []},
            "disturbance": {"gust_accel_rms_m_s2": 0.0},
            "gnss": {"while_good_error": model, "profile": [{"start_s": 0.0, "h_acc_m": h_acc_m}]},
        }
    )
    truth = VehicleTruth(scenario)
    return GnssModel.from_scenario(scenario, truth), truth


def _errors(model: GnssModel, truth: VehicleTruth, t: np.ndarray) -> np.ndarray:
    pos = truth.sample(t).position_ned_m
    return np.array([[f.north_m - p[0], f.east_m - p[1]] for f, p in zip(map(model.fix, t), pos, strict=True)])


def test_gauss_markov_while_good_has_its_sigma_and_correlation():
    model, truth = _receiver("gauss_markov", h_acc_m=1.0)
    t = np.arange(0.0, 590.0, 1.0)
    err = _errors(model, truth, t)
    radial_rms = math.sqrt(np.mean(np.sum(err**2, axis=1)))
    assert 0.5 < radial_rms < 1.6  # 1 m radial 1 sigma: ten correlation times of one run
    lag = 60
    corr = np.mean([np.corrcoef(err[:-lag, k], err[lag:, k])[0, 1] for k in range(2)])
    assert 0.05 < corr < 0.75  # exp(-1) = 0.37 at one correlation time
    assert np.corrcoef(err[:-1, 0], err[1:, 0])[0, 1] > 0.95  # smooth from one second to the next


def test_none_while_good_is_the_truth():
    model, truth = _receiver("none")
    err = _errors(model, truth, np.arange(0.0, 60.0, 0.5))
    assert np.max(np.abs(err)) < 1e-6


def _scene() -> Scene:
    return Scene(landmarks=(ChessboardLandmark(9, 7, 0.1),))


def _pose() -> tuple[np.ndarray, np.ndarray]:
    return camera_to_ned(0.0, math.radians(55.0), math.radians(45.0)), np.array([-5.657, -5.657, -5.0])


def test_rolling_shutter_bands_of_one_pose_render_the_global_shutter_image():
    R, C = _pose()
    plain = render_frame(_scene(), PAPER_CAMERA, R, C, np.random.default_rng(0))
    bands = tuple((first, R, C) for first in range(0, 1080, 30))
    banded = render_frame(_scene(), PAPER_CAMERA, R, C, np.random.default_rng(0), row_bands=bands)
    diff = np.abs(plain.gray.astype(int) - banded.gray.astype(int))
    assert np.mean(diff) < 0.05
    assert np.max(diff) <= 2
    assert banded.center_px == pytest.approx(plain.center_px)


def test_rolling_shutter_draws_each_band_from_its_own_pose():
    R, C = _pose()
    # The camera pans while the rows are read: each band is turned a little more about the vertical.
    bands = tuple((first, rot_z(math.radians(0.002 * first)) @ R, C) for first in range(0, 1080, 30))
    frame = render_frame(_scene(), PAPER_CAMERA, R, C, np.random.default_rng(0), row_bands=bands)
    mid = project_ned(PAPER_CAMERA, R, C, np.zeros((1, 3)))[0][0]
    assert abs(frame.center_px[0] - mid[0]) > 5.0  # not where the middle pose puts it
    band = next(b for b, nxt in zip(bands, [*bands[1:], (1080,)], strict=True) if b[0] <= frame.center_px[1] < nxt[0])
    own = project_ned(PAPER_CAMERA, band[1], band[2], np.zeros((1, 3)))[0][0]
    assert frame.center_px == pytest.approx(tuple(own), abs=1e-6)
    # Every corner, each from its own band, is inside the image.
    assert frame.visible


def test_boresight_rotation_is_the_drawn_small_rotation():
    w = np.radians([0.3, -0.5, 0.2])
    R = rotation_from_vector(w)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    skew = 0.5 * (R - R.T)
    np.testing.assert_allclose([skew[2, 1], skew[0, 2], skew[1, 0]], np.sin(np.linalg.norm(w)) * w / np.linalg.norm(w))


def test_field_nomag_flies_a_gimbal_without_a_magnetometer():
    scenario = load_scenario("field-nomag")
    assert scenario.gimbal.backend == "siyi"
    assert not draw_field_errors(scenario).magnetometer_disturbed
    assert draw_field_errors(load_scenario("field-realistic")).magnetometer_disturbed


def test_boards_laid_off_level_by_key_and_the_report_says_by_how_much(field_realistic_draws):
    draws = field_realistic_draws
    assert np.std([d.survey_level_deg[0] for d in draws]) == pytest.approx(0.2, rel=0.15)
    assert draws[0].report()["survey_level_error_deg"] == [[round(float(x), 4) for x in draws[0].survey_level_deg[0]]]
    # The shipped field scenarios survey position and yaw only: their boards lie level.
    for name in ("field-realistic", "field-realistic-rtk", "field-nomag"):
        assert not np.any(draw_field_errors(load_scenario(name)).survey_level_deg), name
    level = draw_field_errors(_laid_off_level(load_scenario("field-realistic"), 0.0))
    assert np.array_equal(level.survey_ned_m, draws[0].survey_ned_m)  # the others drawn as before
    assert np.array_equal(level.survey_yaw_deg, draws[0].survey_yaw_deg)
    assert not np.any(draw_field_errors(load_scenario("paper-field")).survey_level_deg)


def test_a_board_laid_off_level_is_drawn_tilted_and_its_pose_reads_the_tilt():
    from pbvs_companion.estimation.landmark_azimuth import measure_landmark_attitude, rotation_vector
    from pbvs_companion.sim.render import landmark_points_ned, landmark_to_image_homography

    level_rad = (math.radians(0.3), math.radians(-0.2))
    board = ChessboardLandmark(9, 7, 0.1, north_m=1.0, east_m=-0.5, yaw_rad=0.4, level_rad=level_rad)
    flat = ChessboardLandmark(9, 7, 0.1, north_m=1.0, east_m=-0.5, yaw_rad=0.4)
    R_nc, cam = camera_to_ned(0.02, math.atan2(8.0, 5.0), 0.3), np.array([-6.0, -4.0, -5.0])
    corners_px, _ = project_ned(PAPER_CAMERA, R_nc, cam, landmark_points_ned(board)[1:])
    # The renderer's warp puts each point of the level board where the tilted truth says it is.
    H = landmark_to_image_homography(PAPER_CAMERA, R_nc, cam, board)
    flat_ne = np.column_stack([landmark_points_ned(flat)[1:, :2], np.ones(4)]) @ H.T
    assert np.allclose(flat_ne[:, :2] / flat_ne[:, 2:], corners_px, atol=1e-6)
    assert np.max(np.abs(project_ned(PAPER_CAMERA, R_nc, cam, landmark_points_ned(flat)[1:])[0] - corners_px)) > 0.05
    frame = render_frame(Scene(landmarks=(board,)), PAPER_CAMERA, R_nc, cam, np.random.default_rng(0))
    assert np.allclose(frame.truths[0].corners_px, corners_px)
    # The daemon, told the board lies level, reads the camera turned by minus the board's level.
    measured = measure_landmark_attitude(
        corners_px,
        0,
        width_m=0.9,
        height_m=0.7,
        yaw_rad=0.4,
        symmetry=1,
        camera_matrix=PAPER_CAMERA.K,
        distortion=np.zeros(5),
        R_prior=R_nc,
        prior_azimuth_sigma_rad=0.01,
        corner_sigma_px=0.2,
        max_normal_deg=10.0,
    )
    assert measured is not None
    assert np.allclose(rotation_vector(measured.R_nc @ R_nc.T)[:2], -np.array(level_rad), atol=math.radians(0.005))

"""Every detector on rendered frames with known truth: accuracy, rotation, tilt, blur, noise, occlusion."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vision_helpers import CAMERA, center_error_px, look_at

from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.sim.render import ArucoLandmark, ChessboardLandmark, Scene
from pbvs_companion.vision import make_detector
from pbvs_companion.vision.camera import PinholeCamera
from pbvs_companion.vision.detector import Roi
from pbvs_companion.vision.lattice import outer_corners
from pbvs_companion.vision.pose import landmark_range

ARUCO = Scene(landmarks=(ArucoLandmark(7, 0.8, yaw_rad=0.4),), ground_seed=21)
BOARD = Scene(landmarks=(ChessboardLandmark(9, 7, 0.2, yaw_rad=-0.3),), ground_seed=22)
EMPTY = Scene(landmarks=(), ground_seed=23)
_K = np.array([[CAMERA.fx_px, 0.0, CAMERA.cx_px], [0.0, CAMERA.fy_px, CAMERA.cy_px], [0.0, 0.0, 1.0]])

# (tilt, azimuth, roll, distance, offset) poses: nadir to 60 deg of tilt, turned image, off-centre.
POSES = [
    (0.0, 0.0, 0.0, 8.0, (0, 0)),
    (20.0, 135.0, 30.0, 9.0, (250, -120)),
    (40.0, 250.0, -60.0, 10.0, (-300, 150)),
    (50.0, 45.0, 90.0, 11.0, (100, 200)),
    (60.0, 300.0, 15.0, 12.0, (-150, -180)),
]
KINDS = {"aruco": (ARUCO, 0.3), "chessboard": (BOARD, 0.3), "contour": (BOARD, 1.0)}


def _detector(kind: str):
    return make_detector(kind, dictionary="4X4_50", pattern=(8, 6), ids=[7] if kind == "aruco" else None)


@pytest.mark.parametrize("kind", list(KINDS))
def test_centre_accuracy_over_rotation_and_tilt(kind):
    scene, limit = KINDS[kind]
    det = _detector(kind)
    errors = []
    for tilt, az, roll, dist, off in POSES:
        frame = look_at(scene, tilt_deg=tilt, azimuth_deg=az, roll_deg=roll, distance_m=dist, offset_px=off)
        found = det.detect(frame.gray, None, 123)
        assert len(found) == 1, (tilt, az, roll)
        d = found[0]
        assert d.t_ns == 123
        assert d.detector == det.name
        assert len(d.corners_px) == 4
        if kind == "aruco":
            assert d.marker_id == 7
            # ArUco reports the marker's own corner order, as the renderer's truth does.
            assert np.max(np.linalg.norm(np.array(d.corners_px) - np.array(frame.corners_px), axis=1)) < 1.0
        errors.append(center_error_px(d.center_px, frame.center_px))
    assert max(errors) < 2.5 * limit
    assert float(np.median(errors)) <= limit


@pytest.mark.parametrize("kind", list(KINDS))
def test_blur_and_noise(kind):
    scene, limit = KINDS[kind]
    det = _detector(kind)
    errors = []
    for k, (blur, sigma) in enumerate([((6.0, 2.0), 3.0), ((-3.0, 5.0), 4.0), ((0.0, 0.0), 6.0)]):
        frame = look_at(
            scene, tilt_deg=35.0, azimuth_deg=60.0 * k, distance_m=10.0, blur_motion_px=blur, noise_sigma=sigma, seed=k
        )
        found = det.detect(frame.gray, None, 0)
        assert len(found) == 1
        errors.append(center_error_px(found[0].center_px, frame.center_px))
    assert float(np.median(errors)) <= 1.5 * limit


@pytest.mark.parametrize("kind", list(KINDS))
def test_no_landmark_gives_no_detection(kind):
    det = _detector(kind)
    for k, (tilt, az, roll, dist, off) in enumerate(POSES):
        frame = look_at(
            EMPTY, tilt_deg=tilt, azimuth_deg=az, roll_deg=roll, distance_m=dist, offset_px=off, noise_sigma=3.0, seed=k
        )
        assert det.detect(frame.gray, None, 0) == []


@pytest.mark.parametrize("kind", list(KINDS))
def test_roi_restricts_the_search_and_reports_full_frame_pixels(kind):
    scene, limit = KINDS[kind]
    det = _detector(kind)
    frame = look_at(scene, tilt_deg=30.0, distance_m=10.0, offset_px=(400, 200))

    u, v = frame.center_px
    found = det.detect(frame.gray, Roi.around((u, v), 500, 400), 0)
    assert len(found) == 1
    assert center_error_px(found[0].center_px, frame.center_px) < 2.5 * limit
    assert det.detect(frame.gray, Roi(0, 0, 300, 300), 0) == []


def _occlude(gray: np.ndarray, center, radius_px: float, value: int) -> np.ndarray:
    out = gray.copy()
    cv2.circle(out, (round(center[0]), round(center[1])), round(radius_px), value, -1, cv2.LINE_AA)
    return out


def test_aruco_light_occlusion_is_corrected_and_heavy_occlusion_is_never_wrong():
    det = _detector("aruco")
    frame = look_at(ARUCO, tilt_deg=30.0, distance_m=8.0)
    corners = np.array(frame.corners_px)
    side = np.linalg.norm(corners[1] - corners[0])
    # A small object over one inner module: the dictionary's error correction absorbs it.
    spot = corners[0] + (corners[2] - corners[0]) * 0.3
    light = _occlude(frame.gray, spot, side / 14, 200)
    found = det.detect(light, None, 0)
    assert len(found) == 1
    assert center_error_px(found[0].center_px, frame.center_px) < 0.5
    # A third of the marker hidden: it may be lost, but never reported in the wrong place.
    heavy = _occlude(frame.gray, corners[1], side * 0.5, 90)
    for d in det.detect(heavy, None, 0):
        assert center_error_px(d.center_px, frame.center_px) < 1.0


@pytest.mark.parametrize("kind", ["chessboard", "contour"])
def test_board_partial_occlusion(kind):
    det = _detector(kind)
    frame = look_at(BOARD, tilt_deg=30.0, distance_m=9.0)
    tl, tr, br, _ = (np.array(c) for c in frame.corners_px)
    square = np.linalg.norm(tr - tl) / 9
    # A leaf on one edge square: the board is still found, within the accuracy target.
    near_edge = tl + (br - tl) * 0.06
    light = _occlude(frame.gray, near_edge, square * 0.35, 200)
    found = det.detect(light, None, 0)
    if kind == "contour":
        assert len(found) == 1
        assert center_error_px(found[0].center_px, frame.center_px) < 1.0
    # Half the board hidden: no detection, or a correct one.
    heavy = _occlude(frame.gray, (tl + br) / 2, square * 3.0, 120)
    for d in det.detect(heavy, None, 0):
        assert center_error_px(d.center_px, frame.center_px) < 1.0


def test_aruco_several_markers_each_with_its_id():
    scene = Scene(
        landmarks=(ArucoLandmark(3, 0.6, east_m=-1.0), ArucoLandmark(9, 0.6, east_m=1.0, yaw_rad=1.0)), ground_seed=21
    )
    frame = look_at(scene, tilt_deg=25.0, azimuth_deg=10.0, distance_m=9.0)
    found = {d.marker_id: d for d in make_detector("aruco").detect(frame.gray, None, 0)}
    assert set(found) == {3, 9}
    for truth in frame.truths:
        assert center_error_px(found[truth.marker_id].center_px, truth.center_px) < 0.5
    only = make_detector("aruco", ids=[9]).detect(frame.gray, None, 0)
    assert [d.marker_id for d in only] == [9]


@pytest.mark.parametrize("kind", ["aruco", "contour", "chessboard"])
def test_large_photo_is_detected_at_reduced_scale_and_refined_at_full_resolution(kind):
    # A 24 MP phone picture (5664x4248), 50 deg horizontal field of view.
    cam = PinholeCamera.from_fov(5664, 4248, np.radians(65.0))
    scene = ARUCO if kind == "aruco" else BOARD
    frame = look_at(
        scene, tilt_deg=40.0, azimuth_deg=30.0, distance_m=12.0, offset_px=(900, -500), camera=cam, noise_sigma=2.0
    )
    det = make_detector(kind, ids=[7] if kind == "aruco" else None, max_work_px=4_000_000)
    found = det.detect(frame.gray, None, 0)
    assert len(found) == 1
    assert center_error_px(found[0].center_px, frame.center_px) < 0.6


@pytest.mark.parametrize("kind", ["chessboard", "contour"])
@pytest.mark.parametrize("distance_m", [30.0, 36.0])
def test_a_far_tilted_blurred_board_is_found_in_an_enlarged_tracking_roi(kind, distance_m):
    # 0.2 m squares at 30-36 m and 60 deg of tilt: 11-14 px wide, 5-7 px deep, smeared by 3 px.
    # The 3 px erosion that separates the squares at their corners erases them at this size.
    frame = look_at(
        BOARD, tilt_deg=60.0, azimuth_deg=30.0, distance_m=distance_m, blur_motion_px=(3.0, 1.0), noise_sigma=2.0
    )
    xs, ys = zip(*frame.corners_px, strict=True)
    roi = Roi.around(frame.center_px, 1.9 * (max(xs) - min(xs)), 1.9 * (max(ys) - min(ys)))
    plain = _detector(kind)
    plain.max_upscale_work_px = 0
    assert plain.detect(frame.gray, roi, 0) == []
    found = _detector(kind).detect(frame.gray, roi, 0)
    assert len(found) == 1
    assert center_error_px(found[0].center_px, frame.center_px) <= KINDS[kind][1]
    # Never on a whole frame: that is an acquisition, at reduced scale, within its own budget.
    assert _detector(kind).detect(frame.gray, None, 0) == []


def _run_off(count: int):
    """cv2.cornerSubPix that sends the first ``count`` corners 10 px away (blur smeared them)."""
    real = cv2.cornerSubPix

    def refine(image, corners, win, zero, criteria):
        out = real(image, corners, win, zero, criteria)
        out[:count, 0, 0] += 10.0
        return out

    return refine


def test_chessboard_drops_corners_the_refinement_lost_but_not_the_board(monkeypatch):
    frame = look_at(BOARD, tilt_deg=30.0, distance_m=9.0)
    det = _detector("chessboard")
    monkeypatch.setattr(cv2, "cornerSubPix", _run_off(3))
    found = det.detect(frame.gray, None, 0)
    assert len(found) == 1
    assert center_error_px(found[0].center_px, frame.center_px) <= 0.3
    # A quarter of the 48 corners lost or more: the lattice itself is suspect.
    monkeypatch.setattr(cv2, "cornerSubPix", _run_off(13))
    assert det.detect(frame.gray, None, 0) == []


# paper-field's far leg: 0.1 m squares at 12.7 m and 67 deg from nadir, 5-6 px deep.
FAR_BOARD = Scene(landmarks=(ChessboardLandmark(9, 7, 0.1, yaw_rad=0.3),), ground_seed=24)
FAR_POSE = {"tilt_deg": 67.0, "azimuth_deg": 121.0, "distance_m": 12.7, "noise_sigma": 3.0}


# The vertical in FAR_POSE's camera frame, as the daemon gives the range from its attitude: a far,
# foreshortened board's 90-degree-turned twin can fit four corners a pixel off better than itself.
FAR_DOWN_CAM = camera_to_ned(0.0, math.radians(FAR_POSE["tilt_deg"]), math.radians(FAR_POSE["azimuth_deg"])).T @ (
    np.array([0.0, 0.0, 1.0])
)


def _range_error(found, truth_corners, down_cam=FAR_DOWN_CAM) -> float:
    """Relative error of the range from ``found``'s corners against the range from the true ones."""
    measured = landmark_range(found, 0.9, 0.7, _K, np.zeros(5), down_cam)
    true = landmark_range(
        dataclasses.replace(found, corners_px=tuple(map(tuple, truth_corners))), 0.9, 0.7, _K, np.zeros(5), down_cam
    )
    assert measured is not None
    assert true is not None
    return measured.range_m / true.range_m - 1.0


@pytest.mark.parametrize("blur", [(0.0, 3.0), (4.0, 2.0), (5.0, 0.0), (4.0, 4.0)])
def test_chessboard_measures_a_far_smeared_board_the_lattice_finder_misses(blur):
    # A template match puts the corners within about a pixel; refined from there, the board's
    # centre and its range (its apparent size) come from this frame.
    frame = look_at(FAR_BOARD, blur_motion_px=blur, **FAR_POSE)
    truth = np.array(frame.corners_px)
    det = _detector("chessboard")
    roi = Roi.around(frame.center_px, 1.9 * np.ptp(truth[:, 0]), 1.9 * np.ptp(truth[:, 1]))
    assert det.detect(frame.gray, roi, 0) == []
    predicted = truth + np.random.default_rng(1).normal(0.0, 0.5, truth.shape)
    refined = det.refine_from(frame.gray, predicted, 5)
    assert refined is not None
    assert refined.t_ns == 5
    assert not refined.matched
    assert center_error_px(refined.center_px, frame.center_px) < 0.2  # measured 0.02-0.05 px
    assert abs(_range_error(refined, truth)) < 0.005


@settings(max_examples=15, deadline=None)
@given(
    blur_px=st.floats(0.0, 10.0),
    blur_angle_rad=st.floats(0.0, 3.2),
    corner_noise_px=st.floats(0.0, 1.2),
    seed=st.integers(0, 1000),
)
def test_a_refined_board_is_right_or_not_given(blur_px, blur_angle_rad, corner_noise_px, seed):
    # Past about 6 px of smear most corners cannot be measured and the board is refused; what is
    # given is measured. A grid of 1071 cases over these ranges gave 650 boards: range within
    # 1.6 % (its 1-sigma is refined_size_sigma_rel, 0.5 %), centre within 1.5 px, the largest
    # under 6.5-10 px of smear from a prediction 1.2 px off (hence the template's 1-px sigma).
    blur = (blur_px * math.cos(blur_angle_rad), blur_px * math.sin(blur_angle_rad))
    frame = look_at(FAR_BOARD, blur_motion_px=blur, **FAR_POSE)
    truth = np.array(frame.corners_px)
    predicted = truth + np.random.default_rng(seed).normal(0.0, corner_noise_px / math.sqrt(2.0), truth.shape)
    refined = _detector("chessboard").refine_from(frame.gray, predicted, 0)
    if refined is not None:
        assert center_error_px(refined.center_px, frame.center_px) < 2.0
        assert abs(_range_error(refined, truth)) < 0.02


def test_a_far_refined_board_needs_the_attitude_to_tell_its_range_from_its_turned_twin():
    # The case hypothesis once drew: 8 px of smear at 0.25 rad, the corners refined 0.4-1.4 px from
    # the truth. Four corners alone fit the board turned by 90 degrees better (range 20 % long);
    # the level fit, as the daemon chooses it from its attitude, has the range right.
    blur = (8.0 * math.cos(0.25), 8.0 * math.sin(0.25))
    frame = look_at(FAR_BOARD, blur_motion_px=blur, **FAR_POSE)
    truth = np.array(frame.corners_px)
    refined = _detector("chessboard").refine_from(frame.gray, truth, 0)
    assert refined is not None
    assert center_error_px(refined.center_px, frame.center_px) < 0.5
    assert abs(_range_error(refined, truth)) < 0.005  # measured 0.1 %
    assert abs(_range_error(refined, truth, down_cam=None)) > 0.1  # measured 20 %: the twin


@pytest.mark.parametrize("shift_squares", [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0), (0.5, 0.0)])
def test_a_prediction_off_by_a_square_is_not_refined_into_a_board(shift_squares):
    # Shifted by one square the grid's corners still land on corners, and all but its outer row
    # of squares alternate: the edge rows and columns must alternate too.
    frame = look_at(FAR_BOARD, **FAR_POSE)
    truth = np.array(frame.corners_px, dtype=np.float32)
    H = cv2.getPerspectiveTransform(outer_corners(9, 7).astype(np.float32), truth)
    moved = (outer_corners(9, 7) + np.array(shift_squares)).reshape(-1, 1, 2).astype(np.float32)
    predicted = cv2.perspectiveTransform(moved, H).reshape(-1, 2)
    det = _detector("chessboard")
    assert det.refine_from(frame.gray, truth, 0) is not None
    assert det.refine_from(frame.gray, predicted, 0) is None


def test_chessboard_refinement_needs_a_board_where_the_corners_are_predicted():
    # On a texture with no corners each of the two starts stays where it began.
    frame = look_at(EMPTY, **FAR_POSE)
    board = look_at(FAR_BOARD, **FAR_POSE)
    assert _detector("chessboard").refine_from(frame.gray, np.array(board.corners_px), 0) is None

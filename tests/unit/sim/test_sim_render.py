from __future__ import annotations

import math

import numpy as np
import pytest

from pbvs_companion.errors import InputError
from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.sim.render import PAPER_CAMERA as CAMERA
from pbvs_companion.sim.render import (
    SKY_GRAY,
    ArucoLandmark,
    ChessboardLandmark,
    Scene,
    look_at,
    render_frame,
)
from pbvs_companion.vision.blur import motion_blur_kernel
from pbvs_companion.vision.camera import PinholeCamera
from pbvs_companion.vision.detector import diagonal_center

SCENE = Scene(landmarks=(ArucoLandmark(3, 1.0),), ground_seed=11)


def test_nadir_view_puts_the_landmark_on_the_principal_point():
    frame = look_at(SCENE, distance_m=12.0)
    assert frame.center_px == pytest.approx((CAMERA.cx_px, CAMERA.cy_px), abs=1e-6)
    assert frame.gray.shape == (1080, 1920)
    assert frame.gray.dtype == np.uint8
    side_px = 1.0 * CAMERA.fx_px / 12.0
    tl, tr, _br, bl = (np.array(c) for c in frame.corners_px)
    assert np.linalg.norm(tr - tl) == pytest.approx(side_px, rel=1e-6)
    # Top of the image is north, right is east: the marker's top-left corner is up-left.
    assert tl[0] < tr[0]
    assert tl[1] < bl[1]
    # The marker is dark inside its white margin, at the right place.
    c = (round(frame.center_px[0]), round(frame.center_px[1]))
    ring = frame.gray[c[1] - int(side_px * 0.55), c[0]]
    assert ring > 180


def test_truth_centre_is_the_diagonal_intersection_not_the_centroid():
    frame = look_at(SCENE, tilt_deg=60.0, azimuth_deg=20.0, distance_m=12.0, offset_px=(300, -200))
    corners = np.array(frame.corners_px)
    assert frame.center_px == pytest.approx(diagonal_center(corners), abs=1e-6)
    assert math.dist(corners.mean(0), frame.center_px) > 0.3  # perspective moves the centroid


def test_render_is_deterministic_for_a_seed_and_noise_differs_between_seeds():
    a = look_at(SCENE, tilt_deg=30, noise_sigma=3.0, seed=5)
    b = look_at(SCENE, tilt_deg=30, noise_sigma=3.0, seed=5)
    c = look_at(SCENE, tilt_deg=30, noise_sigma=3.0, seed=6)
    assert np.array_equal(a.gray, b.gray)
    assert not np.array_equal(a.gray, c.gray)
    clean = look_at(SCENE, tilt_deg=30)
    diff = a.gray.astype(float) - clean.gray.astype(float)
    assert 2.0 < diff.std() < 4.0


def test_visibility_and_landmark_out_of_view():
    frame = look_at(SCENE, distance_m=10.0, target_ne=(30.0, 0.0))
    assert not frame.visible
    assert not (0 <= frame.center_px[1] <= 1079)


def test_sky_above_the_horizon():
    R = camera_to_ned(0.0, math.radians(85.0), 0.0)
    frame = render_frame(SCENE, CAMERA, R, np.array([0.0, 0.0, -5.0]), np.random.default_rng(0))
    assert np.all(frame.gray[0, :] == SKY_GRAY)
    assert np.mean(frame.gray[-1, :] == SKY_GRAY) < 0.05


def test_camera_below_ground_is_refused():
    with pytest.raises(InputError, match="above the ground"):
        render_frame(SCENE, CAMERA, np.eye(3), np.array([0.0, 0.0, 1.0]), np.random.default_rng(0))


def test_blur_kernel_is_normalised_and_centred():
    k = motion_blur_kernel((7.0, -3.0))
    assert k is not None
    assert k.sum() == pytest.approx(1.0, abs=1e-6)
    half = k.shape[0] // 2
    yy, xx = np.mgrid[-half : half + 1, -half : half + 1]
    assert float((k * xx).sum()) == pytest.approx(0.0, abs=1e-5)
    assert float((k * yy).sum()) == pytest.approx(0.0, abs=1e-5)
    assert motion_blur_kernel((0.1, 0.1)) is None


def test_distortion_moves_the_truth_with_the_lens():
    cam = PinholeCamera(640, 360, 600.0, 600.0, 319.5, 179.5, (-0.2, 0.05, 0.0, 0.0, 0.0))
    frame = look_at(SCENE, distance_m=15.0, offset_px=(250.0, 120.0), camera=cam)
    pinhole = PinholeCamera(640, 360, 600.0, 600.0, 319.5, 179.5)
    ideal = look_at(SCENE, distance_m=15.0, offset_px=(250.0, 120.0), camera=pinhole).center_px
    assert ideal[0] > 319.5 + 200.0
    # Barrel distortion pulls the point toward the centre; undistorting gives the ideal point back.
    assert frame.center_px[0] < ideal[0] - 1.0
    assert cam.undistort_px(*frame.center_px) == pytest.approx(ideal, abs=0.05)


def test_chessboard_truth_corners_and_centre():
    board = ChessboardLandmark(9, 7, 0.2, north_m=1.0, east_m=-2.0)
    frame = look_at(Scene(landmarks=(board,), ground_seed=11), target_ne=(1.0, -2.0), distance_m=10.0)
    assert frame.center_px == pytest.approx((959.5, 539.5), abs=1e-6)
    tl, tr, _, bl = (np.array(c) for c in frame.corners_px)
    assert np.linalg.norm(tr - tl) == pytest.approx(1.8 * CAMERA.fx_px / 10.0, rel=1e-6)
    assert np.linalg.norm(bl - tl) == pytest.approx(1.4 * CAMERA.fx_px / 10.0, rel=1e-6)

"""The simulated camera's smear: the image motion of the landmark in view, not of landmark 0 wherever it is."""

from __future__ import annotations

import math

import numpy as np

from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.sim.camera_source import smeared_point_ned
from pbvs_companion.sim.render import PAPER_CAMERA as CAMERA
from pbvs_companion.sim.render import project_ned

# A corridor's first two markers (NED metres from marker 0): marker 1 is 30 m on and 10 m east.
MAP_NED = np.array([[0.0, 0.0, 0.0], [30.0, 10.0, 0.0]])


def _looking_at(camera_ned: np.ndarray, target_ned: np.ndarray) -> np.ndarray:
    """R_nc of a camera at ``camera_ned`` whose optical axis points at ``target_ned``."""
    d = target_ned - camera_ned
    tilt = math.atan2(math.hypot(d[0], d[1]), d[2])  # from the nadir
    return camera_to_ned(0.0, tilt, math.atan2(d[1], d[0]))


def test_the_smear_is_the_landmark_in_view_not_landmark_0_behind_at_a_grazing_angle() -> None:
    # 8 m up, abeam of marker 1 (5 m west of it), looking at it: marker 0 is 30 m behind, just in
    # front of the camera's plane and far outside the image.
    position = np.array([30.0, 5.0, -8.0])
    R_nc = _looking_at(position, MAP_NED[1])
    uv, front = project_ned(CAMERA, R_nc, position, MAP_NED)
    assert front[0]
    assert not (0 <= uv[0, 0] < CAMERA.width_px and 0 <= uv[0, 1] < CAMERA.height_px)
    assert np.array_equal(smeared_point_ned(CAMERA, (R_nc, position), MAP_NED), MAP_NED[1])


def test_the_nearest_to_the_centre_of_those_in_view_smears_the_frame() -> None:
    two_in_view = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 2.5, 0.0]])
    position = np.array([0.0, 2.0, -10.0])
    R_nc = _looking_at(position, np.array([0.0, 2.2, 0.0]))
    assert np.array_equal(smeared_point_ned(CAMERA, (R_nc, position), two_in_view), two_in_view[2])


def test_with_no_landmark_in_view_the_origin_smears_it_as_before() -> None:
    position = np.array([15.0, 5.0, -8.0])
    R_nc = _looking_at(position, np.array([15.0, 40.0, 0.0]))  # due east, away from both
    assert np.array_equal(smeared_point_ned(CAMERA, (R_nc, position), MAP_NED), np.zeros(3))
    assert np.array_equal(smeared_point_ned(CAMERA, (R_nc, position), np.empty((0, 3))), np.zeros(3))

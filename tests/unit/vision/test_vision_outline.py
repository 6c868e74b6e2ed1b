"""The ArUco corners lie on the marker's true outline: no half-pixel shrink, so PnP range is unbiased."""

from __future__ import annotations

import numpy as np
import pytest
from vision_helpers import look_at

from pbvs_companion.sim.render import ArucoLandmark, Scene
from pbvs_companion.vision.aruco import ArucoDetector
from pbvs_companion.vision.detector import Roi
from pbvs_companion.vision.outline import refine_outline

MARKER = Scene(landmarks=(ArucoLandmark(0, 1.0, yaw_rad=0.3),), ground_seed=31)
# (tilt, azimuth, roll, distance, offset): the paper-sim geometry, 12-20 m at 40-60 deg of tilt.
POSES = [
    (53.0, 37.0, 0.0, 15.6, (0, 0)),
    (50.0, 110.0, 10.0, 19.0, (40, -25)),
    (58.0, 250.0, -5.0, 18.0, (-60, 30)),
    (40.0, 300.0, 3.0, 12.0, (15, 70)),
]


def _outward_offsets_px(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Each detected corner's displacement from the truth along the centre-to-corner direction."""
    centre = truth.mean(axis=0)
    out = (truth - centre) / np.linalg.norm(truth - centre, axis=1)[:, None]
    return np.sum((found - truth) * out, axis=1)


@pytest.mark.parametrize("tracking", [False, True])
def test_aruco_corners_are_not_shrunk(tracking):
    det = ArucoDetector("4X4_50", ids=[0])
    offsets = []
    for tilt, az, roll, dist, off in POSES:
        frame = look_at(MARKER, tilt_deg=tilt, azimuth_deg=az, roll_deg=roll, distance_m=dist, offset_px=off)
        cu, cv = frame.center_px
        roi = Roi(round(cu) - 160, round(cv) - 160, 320, 320) if tracking else None
        found = det.detect(frame.gray, roi, 0)
        assert len(found) == 1
        offsets.append(_outward_offsets_px(np.array(found[0].corners_px), np.array(frame.corners_px)))
    offsets = np.concatenate(offsets)
    # The contour fit alone was 0.4-0.9 px inside (a 1 % range bias at 110 px of marker).
    assert abs(float(np.mean(offsets))) < 0.1
    assert float(np.max(np.abs(offsets))) < 0.35


def test_refine_outline_moves_a_shrunk_quad_out_and_keeps_a_bad_one():
    frame = look_at(MARKER, tilt_deg=45.0, azimuth_deg=20.0, distance_m=14.0)
    truth = np.array(frame.corners_px)
    centre = truth.mean(axis=0)
    shrunk = centre + (truth - centre) * 0.99
    refined = refine_outline(frame.gray, shrunk, module_px=20.0)
    assert np.max(np.linalg.norm(refined - truth, axis=1)) < 0.15
    assert np.max(np.linalg.norm(shrunk - truth, axis=1)) > 0.5
    # Far off the marker the fit finds no edge where it is told to look: the input comes back.
    wrong = shrunk + np.array([400.0, 0.0])
    np.testing.assert_array_equal(refine_outline(frame.gray, wrong, module_px=20.0), wrong)

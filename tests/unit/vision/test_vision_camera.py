from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.config.camera import CameraConfig
from pbvs_companion.errors import InputError
from pbvs_companion.vision.camera import PinholeCamera, load_calibration, save_calibration

DISTORTED = PinholeCamera(1280, 720, 1000.0, 1002.0, 641.0, 359.0, (-0.12, 0.05, 0.001, -0.0005, 0.0), 0.31)


def test_calibration_file_round_trip(tmp_path):
    path = tmp_path / "camera.json"
    save_calibration(DISTORTED, path)
    data = json.loads(path.read_text())
    assert data["fx"] == 1000.0
    assert data["dist"][0] == -0.12
    assert data["rms"] == 0.31
    assert load_calibration(path) == DISTORTED


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("not json", "cannot read"),
        ("[1, 2]", "not a JSON object"),
        ('{"width": 10, "height": 10, "fx": 1, "fy": 1, "cx": 1}', "missing key 'cy'"),
        ('{"width": 10, "height": 10, "fx": -1, "fy": 1, "cx": 1, "cy": 1}', "focal"),
        ('{"width": 10, "height": 10, "fx": 1, "fy": 1, "cx": 1, "cy": 1, "dist": [0, 0, 0]}', "coefficients"),
    ],
)
def test_bad_calibration_file_is_an_input_error(tmp_path, text, reason):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(InputError, match=reason):
        load_calibration(path)


def test_missing_calibration_file(tmp_path):
    with pytest.raises(InputError, match="no such calibration file"):
        load_calibration(tmp_path / "nope.json")


def test_from_config_prefers_the_calibration_file(tmp_path):
    path = tmp_path / "cam.json"
    save_calibration(DISTORTED, path)
    assert PinholeCamera.from_config(CameraConfig(calibration_file=path)) == DISTORTED
    cam = PinholeCamera.from_config(CameraConfig())
    assert cam.fx_px == pytest.approx(2058.9)
    assert not cam.has_distortion


@settings(max_examples=60, deadline=None)
@given(st.floats(0, 1279), st.floats(0, 719))
def test_undistort_inverts_distort(u, v):
    raw = DISTORTED.distort_points(np.array([[u, v]]))[0]
    back = DISTORTED.undistort_px(raw[0], raw[1])
    assert back == pytest.approx((u, v), abs=1e-3)


def test_undistort_moves_edge_points_and_not_the_centre():
    assert DISTORTED.undistort_px(641.0, 359.0) == pytest.approx((641.0, 359.0), abs=1e-9)
    # Barrel distortion (k1 < 0) pulls the image edge inwards; undistorting pushes it out.
    u, _ = DISTORTED.undistort_px(1200.0, 359.0)
    assert u > 1200.5


def test_scaled_keeps_the_field_of_view():
    cam = PinholeCamera.from_fov(1920, 1080, np.radians(50))
    half = cam.scaled(960, 540)
    assert half.fx_px == pytest.approx(cam.fx_px / 2)
    assert half.cx_px == pytest.approx(479.5)

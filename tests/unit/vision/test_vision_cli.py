from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from vision_helpers import look_at

from pbvs_companion import cli
from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.sim.render import ArucoLandmark, ChessboardLandmark, Scene, render_frame
from pbvs_companion.vision.camera import PinholeCamera, load_calibration


@pytest.fixture
def run_cli(monkeypatch):
    # Only this issue's subcommands: others may not exist on this branch yet.
    monkeypatch.setattr(cli, "SUBCOMMAND_MODULES", ("detect", "bench", "calibrate"))
    return cli.main


def test_detect_json_line_per_image(tmp_path, capsys, run_cli):
    scene = Scene(landmarks=(ArucoLandmark(5, 0.8),), ground_seed=31)
    frame = look_at(scene, tilt_deg=30.0, distance_m=9.0, noise_sigma=2.0)
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), frame.gray)
    assert run_cli(["detect", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip())
    assert doc["image"] == str(path)
    assert doc["width"] == 1920
    assert doc["height"] == 1080
    (det,) = doc["detections"]
    assert det["id"] == 5
    assert len(det["corners_px"]) == 4
    assert math.dist(det["center_px"], frame.center_px) < 0.5


def test_detect_human_output_for_a_board(tmp_path, capsys, run_cli):
    scene = Scene(landmarks=(ChessboardLandmark(9, 7, 0.2),), ground_seed=31)
    path = tmp_path / "board.jpg"
    cv2.imwrite(str(path), look_at(scene, tilt_deg=20.0, distance_m=9.0).gray)
    assert run_cli(["detect", str(path), "--detector", "chessboard", "--pattern", "8x6"]) == 0
    out = capsys.readouterr().out
    assert "1 chessboard detection" in out
    assert "board: centre (959." in out


def test_detect_unreadable_file_is_exit_2(tmp_path, capsys, run_cli):
    bad = tmp_path / "not-an-image.jpg"
    bad.write_bytes(b"garbage")
    assert run_cli(["detect", str(bad), str(tmp_path / "missing.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2
    assert all("cannot read image" in line for line in err)


@pytest.mark.parametrize(
    ("args", "message"), [(["--pattern", "8by6"], "COLSxROWS"), (["--dictionary", "9X9_1"], "unknown ArUco")]
)
def test_detect_bad_options_are_exit_2(tmp_path, capsys, run_cli, args, message):
    path = tmp_path / "x.png"
    cv2.imwrite(str(path), np.zeros((20, 20), np.uint8))
    detector = ["--detector", "chessboard"] if "--pattern" in args else []
    assert run_cli(["detect", str(path), *detector, *args]) == 2
    assert message in capsys.readouterr().err


def test_calibrate_recovers_a_rendered_camera(tmp_path, capsys, run_cli):
    truth = PinholeCamera(800, 600, 700.0, 700.0, 402.0, 297.0, (-0.15, 0.04, 0.0, 0.0, 0.0))
    scene = Scene(landmarks=(ChessboardLandmark(10, 7, 0.05),), ground_seed=32, clutter=False)
    rng = np.random.default_rng(0)
    paths = []
    for k, (roll, tilt, az) in enumerate(
        [
            (0, 0, 0),
            (20, 25, 0),
            (-30, 30, 90),
            (45, 35, 200),
            (10, 40, 300),
            (-60, 20, 45),
            (80, 30, 135),
            (5, 15, 250),
        ]
    ):
        R = camera_to_ned(math.radians(roll), math.radians(tilt), math.radians(az))
        pos = -0.75 * R[:, 2] + np.array([0.03 * (k % 3 - 1), 0.03 * (k % 2), 0.0])
        frame = render_frame(scene, truth, R, pos, rng, noise_sigma=1.0)
        p = tmp_path / f"view{k}.png"
        cv2.imwrite(str(p), frame.gray)
        paths.append(str(p))
    out = tmp_path / "cam.json"
    assert run_cli(["calibrate", *paths, "--pattern", "9x6", "--square-m", "0.05", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "reprojection error:" in text
    cam = load_calibration(out)
    assert cam.fx_px == pytest.approx(700.0, rel=0.01)
    assert cam.cx_px == pytest.approx(402.0, abs=3.0)
    assert cam.dist[0] == pytest.approx(-0.15, abs=0.03)
    assert cam.rms_px < 0.5


def test_calibrate_with_too_few_views_is_exit_2(tmp_path, capsys, run_cli):
    p = tmp_path / "blank.png"
    cv2.imwrite(str(p), np.full((100, 100), 128, np.uint8))
    assert run_cli(["calibrate", str(p), "--square-m", "0.03"]) == 2
    assert "need at least 3" in capsys.readouterr().err


def test_bench_json_has_the_issue_keys(capsys, run_cli):
    assert run_cli(["bench", "--frames", "12", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["resolution"] == [1920, 1080]
    assert doc["threads"] == 1
    assert set(doc["detectors"]) == {"aruco", "chessboard", "contour"}
    for row in doc["detectors"].values():
        for key in ("track_p50_ms", "track_p99_ms", "acquire_p99_ms", "fps", "detect_rate", "center_err_px_p50"):
            assert key in row
        assert row["detect_rate"] > 0.5
        assert row["false_detection_rate"] == 0.0


def test_detect_a_24_megapixel_phone_photo(tmp_path, capsys, run_cli):
    cam = PinholeCamera.from_fov(5664, 4248, math.radians(65.0))
    scene = Scene(landmarks=(ArucoLandmark(12, 0.5),), ground_seed=33)
    frame = look_at(scene, tilt_deg=35.0, distance_m=15.0, offset_px=(-1200, 700), camera=cam, noise_sigma=2.0)
    path = tmp_path / "IMG_0001.jpg"
    cv2.imwrite(str(path), frame.gray, [cv2.IMWRITE_JPEG_QUALITY, 92])
    assert run_cli(["detect", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["width"], doc["height"]) == (5664, 4248)
    (det,) = doc["detections"]
    assert det["id"] == 12
    assert math.dist(det["center_px"], frame.center_px) < 0.6

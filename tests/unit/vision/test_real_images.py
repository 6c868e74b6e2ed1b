"""Real photographs (tests/data/real): every detector finds at least what OpenCV's default finds.

For ArUco, OpenCV's ``cv2.aruco.ArucoDetector`` with default parameters; for boards,
``cv2.findChessboardCornersSB``. Checked through ``pbvs-companion detect`` (whole images) and
through the daemon's tracker (the configured one, fed the image as a frame sequence), with no
detection that OpenCV does not confirm (docs/vision.md, "Real images").
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from pbvs_companion import cli
from pbvs_companion.config import load_config
from pbvs_companion.vision import tracker_from_config

DATA = Path(__file__).resolve().parents[2] / "data" / "real"
SHIPPED = Path(__file__).resolve().parents[3] / "config" / "pbvs.toml"
MARKER_PHOTOS = {
    "singlemarkersoriginal.jpg": "6X6_250",
    "choriginal.jpg": "6X6_250",
    "chocclusion_original.jpg": "6X6_250",
    "charuco_img_02.jpg": "6X6_250",
    "charuco_img_03.jpg": "6X6_250",
    "wood_orig.jpg": "4X4_50",
}
BOARD_FRAMES = (
    "chessboard_frame-0012.png",
    "chessboard_frame-0021.png",
    "chessboard_frame-0025.png",
    "chessboard_frame-0036.png",
)
BOARD_PATTERN = (9, 6)
MOSAIC_TILES = ("singlemarkersoriginal.jpg", "choriginal.jpg", "charuco_img_02.jpg", "chocclusion_original.jpg")
FRAMES = 6  # frames of one still image fed to the tracker
MAX_CENTER_PX = 2.0  # ours and OpenCV's centre of the same marker (different corner refinements)


def gray(name: str) -> np.ndarray:
    image = cv2.imread(str(DATA / name), cv2.IMREAD_GRAYSCALE)
    assert image is not None, name
    return image


def opencv_markers(image: np.ndarray, dictionary: str) -> list[tuple[int, tuple[float, float]]]:
    """(id, centre) of every marker OpenCV's default ArucoDetector finds."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, f"DICT_{dictionary}"))
    corners, ids, _ = cv2.aruco.ArucoDetector(d, cv2.aruco.DetectorParameters()).detectMarkers(image)
    if ids is None:
        return []
    return [(int(i), tuple(map(float, q.reshape(4, 2).mean(0)))) for q, i in zip(corners, ids.ravel(), strict=True)]


def phone_photo() -> tuple[np.ndarray, list[tuple[int, tuple[float, float]]]]:
    """A 5664x4248 mosaic of the 640x480 photos (markers 19-43 px, as in a 24 MP photo of printed
    markers) and every marker OpenCV's default finds in its tiles (the truth for wrong ids)."""
    tiles = [gray(n) for n in MOSAIC_TILES]
    truth_by_tile = [opencv_markers(t, "6X6_250") for t in tiles]
    rows, truth = [], []
    for r in range(9):
        rows.append(np.hstack([tiles[(r * 9 + c) % 4] for c in range(9)]))
        for c in range(9):
            truth += [(i, (u + 640 * c, v + 480 * r)) for i, (u, v) in truth_by_tile[(r * 9 + c) % 4]]
    return np.vstack(rows)[:4248, :5664].copy(), [t for t in truth if t[1][0] < 5660 and t[1][1] < 4244]


def hd_frame() -> np.ndarray:
    """A 1920x1080 frame: three photos (23 distinct 6X6_250 markers of 19-43 px) over board crops."""
    top = np.hstack([gray("singlemarkersoriginal.jpg"), gray("charuco_img_02.jpg"), gray("wood_orig.jpg")[:480, 1280:]])
    bottom = np.hstack([gray(n)[:600, :640] for n in BOARD_FRAMES[:3]])
    return np.vstack([top, bottom]).copy()


@pytest.fixture
def detect_json(monkeypatch, capsys, tmp_path):
    """``pbvs-companion detect --json`` on an image array or file; returns its detections."""
    monkeypatch.setattr(cli, "SUBCOMMAND_MODULES", ("detect",))

    def run(image: np.ndarray | str, *args: str) -> list[dict]:
        path = str(DATA / image) if isinstance(image, str) else str(tmp_path / "image.png")
        if not isinstance(image, str):
            cv2.imwrite(path, image)
        assert cli.main(["detect", path, "--json", *args]) == 0
        return json.loads(capsys.readouterr().out.strip())["detections"]

    return run


def assert_markers_cover(ours: list[tuple[int | None, tuple[float, float]]], want, truth) -> None:
    """Every marker in ``want`` is in ``ours`` (same id, same place); every one of ours is in ``truth``."""
    missed = [(i, c) for i, c in want if not any(j == i and math.dist(c, d) < MAX_CENTER_PX for j, d in ours)]
    wrong = [(j, d) for j, d in ours if not any(j == i and math.dist(c, d) < MAX_CENTER_PX for i, c in truth)]
    assert not missed, f"missed {len(missed)} of the {len(want)} markers OpenCV finds: {missed[:8]}"
    assert not wrong, f"{len(wrong)} detections OpenCV does not confirm: {wrong[:8]}"


def vision_config(**update):
    return load_config(SHIPPED).vision.model_copy(update=update)


def track(image: np.ndarray, cfg, ids) -> list[list]:
    """The daemon's tracker on ``image`` repeated ``FRAMES`` times at 30 fps: detections per frame."""
    tracker = tracker_from_config(cfg, image.shape[1], image.shape[0], ids)
    return [list(tracker.update(image, k * 33_333_333).detections) for k in range(FRAMES)]


@pytest.mark.parametrize("name", sorted(MARKER_PHOTOS))
def test_detect_finds_every_marker_opencv_finds(name, detect_json):
    dictionary = MARKER_PHOTOS[name]
    want = opencv_markers(gray(name), dictionary)
    assert want, "OpenCV's default finds markers in every photo of the set"
    dets = detect_json(name, "--dictionary", dictionary)
    assert_markers_cover([(d["id"], tuple(d["center_px"])) for d in dets], want, want)


def test_detect_finds_small_markers_in_a_24_mp_photo(detect_json):
    image, truth = phone_photo()
    want = opencv_markers(image, "6X6_250")
    assert len(want) >= 20  # what OpenCV's default keeps at this size: markers above 42 px
    dets = detect_json(image, "--dictionary", "6X6_250")
    assert_markers_cover([(d["id"], tuple(d["center_px"])) for d in dets], want, truth)


@pytest.mark.parametrize("name", sorted(MARKER_PHOTOS))
def test_tracking_path_keeps_every_marker_opencv_finds(name):
    """One tracker per surveyed id, as the daemon runs it: acquired on the first frame, kept after."""
    image = gray(name)
    want = opencv_markers(image, MARKER_PHOTOS[name])
    cfg = vision_config(aruco_dictionary=MARKER_PHOTOS[name])
    for marker_id, center in want:
        for dets in track(image, cfg, [marker_id]):
            assert_markers_cover([(d.marker_id, d.center_px) for d in dets], [(marker_id, center)], want)


def test_tracking_path_acquires_small_markers_in_a_1080p_frame():
    """Markers of 19-43 px at 1080p: below ArUco3's reduced whole-frame search (51 px), above
    OpenCV's default minimum (14 px). Each is acquired within the tracker's search cycle
    (whole frame, then full-resolution tiles) and kept from then on."""
    image = hd_frame()
    want = opencv_markers(image, "6X6_250")
    assert len(want) == 23
    cfg = vision_config(aruco_dictionary="6X6_250")
    cycle = 8  # frames: the whole frame, then tiles of a full-resolution scan between whole frames
    for marker_id, center in want:
        tracker = tracker_from_config(cfg, 1920, 1080, [marker_id])
        results = [tracker.update(image, k * 33_333_333) for k in range(cycle + FRAMES)]
        first = next((k for k, r in enumerate(results) if r.detections), None)
        assert first is not None, marker_id
        assert first < cycle, (marker_id, first)
        for r in results[first:]:
            assert_markers_cover([(d.marker_id, d.center_px) for d in r.detections], [(marker_id, center)], want)


def sb_center(image: np.ndarray) -> tuple[float, float]:
    found, corners = cv2.findChessboardCornersSB(image, BOARD_PATTERN)
    assert found, "findChessboardCornersSB finds the board in every frame of the set"
    cols, rows = BOARD_PATTERN
    board = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), -1).reshape(-1, 2).astype(np.float64)
    H, _ = cv2.findHomography(board, corners.reshape(-1, 2).astype(np.float64), 0)
    c = cv2.perspectiveTransform(np.array([[[(cols - 1) / 2.0, (rows - 1) / 2.0]]]), H)
    return float(c[0, 0, 0]), float(c[0, 0, 1])


@pytest.mark.parametrize("detector", ["chessboard", "contour"])
@pytest.mark.parametrize("name", BOARD_FRAMES)
def test_detect_finds_every_board_sb_finds(name, detector, detect_json):
    want = sb_center(gray(name))
    dets = detect_json(name, "--detector", detector, "--pattern", "9x6")
    assert len(dets) == 1, dets
    assert math.dist(dets[0]["center_px"], want) < MAX_CENTER_PX


@pytest.mark.parametrize("detector", ["chessboard", "contour"])
@pytest.mark.parametrize("name", BOARD_FRAMES)
def test_tracking_path_keeps_every_board_sb_finds(name, detector):
    image = gray(name)
    want = sb_center(image)
    cfg = vision_config(detector=detector, chessboard_pattern=BOARD_PATTERN)
    for k, dets in enumerate(track(image, cfg, None)):
        assert len(dets) == 1, k
        assert math.dist(dets[0].center_px, want) < MAX_CENTER_PX, k

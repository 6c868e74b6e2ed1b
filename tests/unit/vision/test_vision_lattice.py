from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from pbvs_companion.vision.detector import Roi, diagonal_center
from pbvs_companion.vision.lattice import BoardLocator, board_points, fit_board, order_image_corners

COLS, ROWS = 9, 7


def _squares(H: np.ndarray, drop: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Dark-square centres of a 9x7 board seen through the homography H (board squares -> px)."""
    pts = [(x + 0.5, y + 0.5) for y in range(ROWS) for x in range(COLS) if (x + y) % 2 == 0]
    pts = [p for k, p in enumerate(pts) if k not in drop]
    img = cv2.perspectiveTransform(np.array(pts, dtype=np.float64).reshape(-1, 1, 2), H).reshape(-1, 2)
    # What find_squares reports: the square's longest edge in the image.
    tri = cv2.perspectiveTransform(np.array([[[4.0, 3.0]], [[5.0, 3.0]], [[4.0, 4.0]]]), H).reshape(3, 2)
    side = np.full(len(img), max(np.linalg.norm(tri[1] - tri[0]), np.linalg.norm(tri[2] - tri[0])))
    return img, side


def _homography(tilt: float, turn: float, scale: float) -> np.ndarray:
    c, s = np.cos(turn), np.sin(turn)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    P = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, tilt, 1.0]])  # perspective along y
    T = np.array([[scale, 0.0, 600.0], [0.0, scale * 0.55, 400.0], [0.0, 0.0, 1.0]])
    return T @ P @ R


@settings(max_examples=40, deadline=None)
# Perspective term per square: 0.035 makes the far edge 1.25x smaller than the near one (60 deg
# tilt at 8 m for a 1.8 m board is about 1.15x).
@given(st.floats(-0.035, 0.035), st.floats(0, 2 * np.pi), st.floats(20, 60))
# Squashed so far that a square's four nearest neighbours all lie along one line.
@example(-0.033203125, 3.84375, 20.0)
def test_board_centre_is_recovered_through_perspective(tilt, turn, scale):
    H = _homography(tilt, turn, scale)
    c, s = _squares(H)
    fit = fit_board(c, s, COLS, ROWS)
    assert fit is not None
    centre = board_points(fit, np.array([[COLS / 2, ROWS / 2]]))[0]
    truth = cv2.perspectiveTransform(np.array([[[COLS / 2, ROWS / 2]]]), H)[0, 0]
    assert np.linalg.norm(centre - truth) < 1e-3


def test_two_missing_squares_are_tolerated_and_three_are_not():
    H = _homography(0.03, 0.4, 40.0)
    assert fit_board(*_squares(H, drop=(5, 17)), COLS, ROWS) is not None
    assert fit_board(*_squares(H, drop=(5, 17, 20)), COLS, ROWS) is None


def test_an_extra_blob_beside_the_board_is_ignored():
    H = _homography(0.02, 0.9, 40.0)
    c, s = _squares(H)
    extra = cv2.perspectiveTransform(np.array([[[COLS + 0.5, 0.5]]]), H).reshape(1, 2)
    fit = fit_board(np.vstack([c, extra]), np.append(s, s[0]), COLS, ROWS)
    assert fit is not None
    centre = board_points(fit, np.array([[COLS / 2, ROWS / 2]]))[0]
    assert np.linalg.norm(centre - cv2.perspectiveTransform(np.array([[[COLS / 2, ROWS / 2]]]), H)[0, 0]) < 1e-3


def test_wrong_board_size_and_random_blobs_are_rejected():
    H = _homography(0.0, 0.2, 40.0)
    assert fit_board(*_squares(H), 7, 5) is None  # a 9x7 board is not a 7x5 one
    rng = np.random.default_rng(3)
    blobs = rng.uniform(0, 1500, (40, 2))
    assert fit_board(blobs, np.full(40, 25.0), COLS, ROWS) is None


def test_diagonal_centre_and_corner_order():
    quad = np.array([[0.0, 0.0], [10.0, 0.0], [8.0, 6.0], [2.0, 6.0]])
    u, v = diagonal_center(quad)
    # The diagonals (0,0)-(8,6) and (10,0)-(2,6) cross at (5, 3.75).
    assert (u, v) == pytest.approx((5.0, 3.75))
    shuffled = quad[[2, 0, 3, 1]]
    assert np.array_equal(order_image_corners(shuffled), quad)


def test_roi_clip_and_bounding():
    assert Roi(-10, -5, 50, 40).clip(30, 30) == Roi(0, 0, 30, 30)
    assert Roi(40, 40, 5, 5).clip(30, 30) is None
    assert Roi.bounding(np.array([[1.2, 2.7], [5.5, 3.1]])) == Roi(1, 2, 6, 3)
    assert Roi.around((10.0, 10.0), 5, 5) == Roi(8, 8, 5, 5)


def test_a_board_located_at_reduced_scale_reports_full_frame_pixels():
    # A fronto-parallel 9x7 board of 40 px squares in a 1920x1080 frame, searched reduced to
    # about a third of its side: its centre and square size come back in the frame's pixels.
    square_px, x0, y0 = 40, 700, 300
    gray = np.full((1080, 1920), 255, np.uint8)
    for y in range(ROWS):
        for x in range(COLS):
            if (x + y) % 2 == 0:
                u, v = x0 + x * square_px, y0 + y * square_px
                gray[v : v + square_px, u : u + square_px] = 0
    locator = BoardLocator((COLS - 1, ROWS - 1), max_work_px=250_000)
    board = locator.locate(gray, None)
    assert board is not None
    assert board.work.scale < 0.5  # the search really ran reduced
    centre = board.to_full(np.array([[COLS / 2, ROWS / 2]]))[0]
    truth = np.array([x0 + COLS * square_px / 2 - 0.5, y0 + ROWS * square_px / 2 - 0.5])
    assert np.linalg.norm(centre - truth) < 1.5
    assert board.square_px == pytest.approx(square_px, rel=0.05)

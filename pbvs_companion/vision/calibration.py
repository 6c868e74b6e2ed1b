"""Camera calibration from chessboard views (OpenCV's Zhang method) into a :class:`PinholeCamera` (docs/vision.md)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from pbvs_companion.errors import InputError
from pbvs_companion.files import FileError, check_input_file
from pbvs_companion.vision.camera import PinholeCamera
from pbvs_companion.vision.detector import refine_corners
from pbvs_companion.vision.images import read_gray

_SB_MAX_PX = 2_000_000  # larger views are searched reduced, then refined at full resolution
_VIDEO_SUFFIXES = {".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".h264"}


@dataclass(frozen=True, slots=True)
class CalibrationResult:
    camera: PinholeCamera
    views_used: int
    views_total: int
    per_view_rms_px: tuple[float, ...]


def find_board_corners(gray: NDArray[np.uint8], pattern: tuple[int, int]) -> NDArray[np.float64] | None:
    """Inner corners of a chessboard (findChessboardCornersSB), shape (cols*rows, 2), or None."""
    h, w = gray.shape
    scale = min(1.0, (_SB_MAX_PX / (h * w)) ** 0.5)
    img = gray if scale >= 1.0 else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    ok, corners = cv2.findChessboardCornersSB(img, pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY)
    if not ok:
        return None
    pts = corners.reshape(-1, 2).astype(np.float64)
    if scale < 1.0:
        pts = (pts + 0.5) / scale - 0.5
        g = pts.reshape(pattern[1], pattern[0], 2)
        step = min(np.linalg.norm(np.diff(g, axis=1), axis=2).min(), np.linalg.norm(np.diff(g, axis=0), axis=2).min())
        pts = refine_corners(gray, pts, int(np.clip(0.3 * step, 2, 15)))
    return pts


def iter_views(paths: Iterable[str], every: int = 15) -> Iterator[tuple[str, NDArray[np.uint8]]]:
    """Grayscale views from image files, and every ``every``-th frame of video files."""
    for path in paths:
        if Path(path).suffix.lower() in _VIDEO_SUFFIXES:
            try:
                check_input_file(path)
            except FileError as exc:
                raise InputError(f"cannot open video {path!r}: {exc.reason}") from None
            cap = cv2.VideoCapture(path)
            if not cap.isOpened():
                raise InputError(f"cannot open video {path!r}")
            k = 0
            try:
                while True:
                    ok, frame = cap.read()
                    if not ok:
                        break
                    if k % every == 0:
                        yield f"{path}#{k}", cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
                    k += 1
            finally:
                cap.release()
            if k == 0:
                raise InputError(f"cannot read video {path!r}")
            continue
        yield path, read_gray(path)


def calibrate(
    views: Iterable[tuple[str, NDArray[np.uint8]]],
    pattern: tuple[int, int],
    square_m: float,
    *,
    fix_k3: bool = True,
) -> CalibrationResult:
    """Calibrate from views of a chessboard with ``pattern`` inner corners and ``square_m`` squares."""
    obj = np.zeros((pattern[0] * pattern[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0 : pattern[0], 0 : pattern[1]].T.reshape(-1, 2) * square_m
    obj_pts, img_pts = [], []
    size: tuple[int, int] | None = None
    total = 0
    for name, gray in views:
        total += 1
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif (gray.shape[1], gray.shape[0]) != size:
            raise InputError(
                f"{name}: size {gray.shape[1]}x{gray.shape[0]} differs from the first view's {size[0]}x{size[1]}"
            )
        pts = find_board_corners(gray, pattern)
        if pts is not None:
            obj_pts.append(obj)
            img_pts.append(pts.astype(np.float32).reshape(-1, 1, 2))
    if size is None:
        raise InputError("no views given")
    if len(img_pts) < 3:
        raise InputError(
            f"the {pattern[0]}x{pattern[1]} board was found in {len(img_pts)} of {total} views; need at least 3"
        )
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj_pts, img_pts, size, None, None, flags=flags)
    per_view = []
    for o, i, r, t in zip(obj_pts, img_pts, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj - i).reshape(-1, 2) ** 2, axis=1)))))
    d = tuple(float(x) for x in dist.ravel()[:5])
    cam = PinholeCamera(size[0], size[1], float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), d, float(rms))
    return CalibrationResult(cam, len(img_pts), total, tuple(per_view))

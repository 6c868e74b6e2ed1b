"""ArUco marker detector (cv2.aruco.ArucoDetector), tuned for speed, with full-resolution refinement."""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable

import cv2
import numpy as np

from pbvs_companion.errors import InputError
from pbvs_companion.messages import Detection
from pbvs_companion.vision.detector import Gray, Roi, WorkImage, cut, diagonal_center, refine_corners
from pbvs_companion.vision.outline import refine_outline

# Cost model, measured by tools/vision_bench.py on a 2-core x86 (one thread), p99 with margin:
# fixed overhead + per working megapixel, ArUco3 mode over large regions, classic in small ROIs.
_COST_FIXED_MS = 0.4
_COST_MS_PER_MPX_ARUCO3 = 4.5
_COST_MS_PER_MPX_ROI = 12.0
_COST_MS_PER_MPX_RESIZE = 0.6  # box average by an integer ratio, then bilinear (detector.cut)
_ARUCO3_ABOVE_PX = 400_000


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """A predefined dictionary by its short name (``4X4_50``, ``APRILTAG_36h11``...)."""
    key = name.upper().removeprefix("DICT_")
    attr = getattr(cv2.aruco, f"DICT_{key}", None)
    if attr is None:
        raise InputError(f"unknown ArUco dictionary {name!r}")
    return _dictionary(int(attr))


@functools.lru_cache(maxsize=16)
def _dictionary(code: int) -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(code)


# OpenCV's default thresholding windows (3, 13, 23 px: three passes). The 5/14/23 once used here
# cost the same three passes and lost a real 19 px marker that the default finds (tests/data/real).
_WIN_MIN, _WIN_MAX, _WIN_STEP = 3, 23, 10
# OpenCV's default smallest marker: a perimeter of 3 % of the image's larger side, so a side of
# 0.75 % (14 px at 1080p, 42 px in a 5664 px photo). The full-resolution search reaches it.
DEFAULT_MIN_SIDE_FRAC = 0.0075


def _params(
    aruco3: bool, min_marker_frac: float = 0.01, window_px: int | None = None, min_perimeter_rate: float | None = None
) -> cv2.aruco.DetectorParameters:
    p = cv2.aruco.DetectorParameters()
    # Line fits to the marker's edges: under motion blur cornerSubPix slides along the smear
    # (p99 3 px at 10 px of blur); the edge-line intersection stays within 0.5 px.
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
    p.adaptiveThreshWinSizeMin, p.adaptiveThreshWinSizeMax, p.adaptiveThreshWinSizeStep = _WIN_MIN, _WIN_MAX, _WIN_STEP
    if window_px is not None:
        # One pass: in a tracking ROI the marker's size, hence its module size, is known.
        p.adaptiveThreshWinSizeMin = p.adaptiveThreshWinSizeMax = window_px
    if min_perimeter_rate is not None:
        p.minMarkerPerimeterRate = min_perimeter_rate
    if aruco3:
        # ArUco3 (Romero-Ramirez 2018): threshold a reduced image sized for the smallest marker
        # wanted, then refine at full resolution. Its reduction keeps a marker only if it is at
        # least minSideLengthCanonicalImg (32) + min_marker_frac x the larger side in pixels (51 px
        # at 1080p): smaller ones are the full-resolution search's (ArucoDetector.search).
        p.useAruco3Detection = True
        p.minMarkerLengthRatioOriginalImg = min_marker_frac
        p.minSideLengthCanonicalImg = 32
    return p


class ArucoDetector:
    """Finds markers of one dictionary; ``ids`` (if given) keeps only the surveyed ones.

    Regions larger than ``max_work_px`` (e.g. 24 MP photos) are reduced (:func:`detector.cut`), detected,
    and each marker re-detected in a full-resolution ROI around it. Over large regions ArUco3 skips
    markers smaller than about 32 px + ``min_marker_frac`` of the region (51 px at 1080p), which is
    what makes whole-frame acquisition cheap; :meth:`search` finds the smaller ones at full
    resolution, tile by tile in the tracker. Tracking ROIs have no size limit.
    """

    def __init__(
        self,
        dictionary: str = "4X4_50",
        ids: Iterable[int] | None = None,
        *,
        max_work_px: int = 2_100_000,
        min_marker_frac: float = 0.01,
        cpu_factor: float = 1.0,
    ) -> None:
        self.name = "aruco"
        self.dictionary = dictionary
        self._dict = aruco_dictionary(dictionary)
        self.ids = None if ids is None else frozenset(int(i) for i in ids)
        self.max_work_px = int(max_work_px)
        self.min_marker_frac = float(min_marker_frac)
        self.cpu_factor = float(cpu_factor)
        self._bits = int(self._dict.markerSize)
        self._det_aruco3 = cv2.aruco.ArucoDetector(self._dict, _params(True, min_marker_frac))
        self._det_roi = cv2.aruco.ArucoDetector(self._dict, _params(False))
        self._det_window: dict[int, cv2.aruco.ArucoDetector] = {}
        self._det_search: dict[float, cv2.aruco.ArucoDetector] = {}

    def cost_ms(self, width_px: int, height_px: int) -> float:
        area = width_px * height_px
        work = min(area, self.max_work_px)
        per_mpx = _COST_MS_PER_MPX_ARUCO3 if area >= 1_500_000 else _COST_MS_PER_MPX_ROI
        resize = _COST_MS_PER_MPX_RESIZE * area / 1e6 if area > self.max_work_px else 0.0
        est = _COST_FIXED_MS + per_mpx * work / 1e6 + resize
        return self.cpu_factor * est

    def search_cost_ms(self, width_px: int, height_px: int) -> float:
        """The p99 of :meth:`search` on a region this size (full resolution, three passes)."""
        return self.cpu_factor * (_COST_FIXED_MS + _COST_MS_PER_MPX_ROI * width_px * height_px / 1e6)

    def _window_detector(self, win: int) -> cv2.aruco.ArucoDetector:
        det = self._det_window.get(win)
        if det is None:
            det = self._det_window[win] = cv2.aruco.ArucoDetector(self._dict, _params(False, window_px=win))
        return det

    def _search_detector(self, perimeter_rate: float) -> cv2.aruco.ArucoDetector:
        key = round(perimeter_rate, 4)
        det = self._det_search.get(key)
        if det is None:
            det = self._det_search[key] = cv2.aruco.ArucoDetector(self._dict, _params(False, min_perimeter_rate=key))
        return det

    def _refine_full(self, gray: Gray, quad: np.ndarray, marker_id: int, side_px: float) -> np.ndarray:
        """Re-detect one marker found at reduced scale in a full-resolution ROI around it."""
        roi = Roi.bounding(quad)
        pad = 0.35 * side_px + 8
        roi = Roi(round(roi.x - pad), round(roi.y - pad), round(roi.w + 2 * pad), round(roi.h + 2 * pad))
        work = cut(gray, roi, self.max_work_px)
        if work is not None:
            corners, ids, _ = self._det_roi.detectMarkers(work.image)
            if ids is not None:
                for q, i in zip(corners, ids.ravel(), strict=True):
                    cand = work.to_full(q.reshape(4, 2))
                    if int(i) == marker_id and np.max(np.linalg.norm(cand - quad, axis=1)) < 0.2 * side_px + 3:
                        return cand
        module_px = side_px / (self._bits + 2)
        return refine_corners(gray, quad, int(np.clip(0.3 * module_px, 2, 15)))

    def detect(self, gray: Gray, roi: Roi | None, t_ns: int) -> list[Detection]:
        work = cut(gray, roi, self.max_work_px)
        if work is None:
            return []
        img = work.image
        if roi is not None and work.scale == 1.0:
            # The ROI-sized window (about one module) finds a blurred marker at the ROI's centre.
            # Alone it lost real 19-29 px markers (tests/data/real) that the smallest of OpenCV's
            # default windows, 3 px, finds: that pass runs where the first found nothing and the
            # modules are under 13 px (the default's next window: markers under ~80 px), so a
            # small marker that is found costs one pass, as before.
            win = _roi_window(min(img.shape))
            found = self._detections(gray, work, self._window_detector(win).detectMarkers(img), t_ns)
            if found or win >= _WIN_MIN + _WIN_STEP:
                return found
            return self._detections(gray, work, self._window_detector(_WIN_MIN).detectMarkers(img), t_ns)
        detector = self._det_aruco3 if img.size > _ARUCO3_ABOVE_PX else self._det_roi
        return self._detections(gray, work, detector.detectMarkers(img), t_ns)

    def search(self, gray: Gray, roi: Roi | None, t_ns: int, min_side_px: float) -> list[Detection]:
        """Markers down to ``min_side_px`` in ``roi`` at full resolution, with OpenCV's default
        thresholds: what ``cv2.aruco.ArucoDetector()`` finds there, refined as :meth:`detect` does.

        ArUco3's reduction in :meth:`detect` loses markers under ~32 px + ``min_marker_frac`` of the
        frame; OpenCV's default keeps them down to 0.75 % of the larger side (``DEFAULT_MIN_SIDE_FRAC``).
        """
        work = cut(gray, roi, gray.size)
        if work is None:
            return []
        rate = min(4.0, 4.0 * float(min_side_px) / max(work.image.shape))
        return self._detections(gray, work, self._search_detector(rate).detectMarkers(work.image), t_ns)

    def _detections(self, gray: Gray, work: WorkImage, found: tuple, t_ns: int) -> list[Detection]:
        corners, ids, _ = found
        if ids is None or len(ids) == 0:
            return []
        out: list[Detection] = []
        for quad, marker_id in zip(corners, ids.ravel(), strict=True):
            mid = int(marker_id)
            if self.ids is not None and mid not in self.ids:
                continue
            full = work.to_full(quad.reshape(4, 2))
            side_px = float(np.mean(np.linalg.norm(np.roll(full, -1, 0) - full, axis=1)))
            if work.scale < 1.0:
                full = self._refine_full(gray, full, mid, side_px)
            # The contour fit's edges lie half a pixel inside the marker's (see vision.outline).
            full = refine_outline(gray, full, side_px / (self._bits + 2))
            quality = float(np.clip(min(np.linalg.norm(np.roll(full, -1, 0) - full, axis=1)) / 40.0, 0.0, 1.0))
            out.append(
                Detection(
                    t_ns=t_ns,
                    center_px=diagonal_center(full),
                    corners_px=tuple((float(u), float(v)) for u, v in full),
                    marker_id=mid,
                    quality=quality,
                    detector=self.name,
                )
            )
        return out


def _roi_window(roi_min_px: int) -> int:
    """The threshold window for a tracking ROI: the tracker keeps the marker at about half the ROI,
    so a module is ~1/12 of its smaller side; the window is about one module."""
    return int(np.clip(roi_min_px / 12.0, 5, 99)) | 1


def merge_detections(first: list[Detection], second: list[Detection]) -> list[Detection]:
    """``first`` plus each marker of ``second`` that ``first`` lacks (same id within half a side)."""
    out = list(first)
    for d in second:
        side = float(np.linalg.norm(np.subtract(d.corners_px[1], d.corners_px[0])))
        if not any(
            o.marker_id == d.marker_id and math.dist(o.center_px, d.center_px) < 0.5 * max(side, 1.0) for o in out
        ):
            out.append(d)
    return out

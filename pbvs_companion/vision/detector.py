"""The detector interface, regions of interest, and the reduction to a working size (docs/vision.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np
from numpy.typing import NDArray

from pbvs_companion.messages import Detection

Gray = NDArray[np.uint8]
Points = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Roi:
    """An axis-aligned pixel rectangle ``[x, x + w) x [y, y + h)`` of the full frame."""

    x: int
    y: int
    w: int
    h: int

    @property
    def area_px(self) -> int:
        return self.w * self.h

    @property
    def center_px(self) -> tuple[float, float]:
        return self.x + (self.w - 1) / 2.0, self.y + (self.h - 1) / 2.0

    def clip(self, width_px: int, height_px: int) -> Roi | None:
        """The part inside a ``width_px`` x ``height_px`` frame, or None if nothing is left."""
        x0, y0 = max(self.x, 0), max(self.y, 0)
        x1, y1 = min(self.x + self.w, width_px), min(self.y + self.h, height_px)
        if x1 <= x0 or y1 <= y0:
            return None
        return Roi(x0, y0, x1 - x0, y1 - y0)

    @classmethod
    def around(cls, center_px: tuple[float, float], w: float, h: float) -> Roi:
        """A ``w`` x ``h`` rectangle centred on ``center_px`` (not clipped)."""
        w_i, h_i = max(1, math.ceil(w)), max(1, math.ceil(h))
        return cls(round(center_px[0] - (w_i - 1) / 2.0), round(center_px[1] - (h_i - 1) / 2.0), w_i, h_i)

    @classmethod
    def bounding(cls, pts_px: Points) -> Roi:
        """The smallest rectangle holding every point of ``pts_px``, shape (n, 2)."""
        p = np.asarray(pts_px, dtype=np.float64).reshape(-1, 2)
        x0, y0 = np.floor(p.min(0)).astype(int)
        x1, y1 = np.ceil(p.max(0)).astype(int)
        return cls(int(x0), int(y0), int(x1 - x0 + 1), int(y1 - y0 + 1))


@runtime_checkable
class Detector(Protocol):
    """A landmark detector: grayscale frame and optional ROI in, detections in full-frame pixels out.

    ``cost_ms(w, h)`` is the detector's worst-case (p99) time for a region of that size on this
    machine, including its own reduced-scale working; the tracker uses it to keep every call
    inside the frame budget.
    """

    name: str

    def detect(self, gray: Gray, roi: Roi | None, t_ns: int) -> list[Detection]: ...

    def cost_ms(self, width_px: int, height_px: int) -> float: ...


@dataclass(frozen=True, slots=True)
class WorkImage:
    """A region cut out of a frame and possibly reduced: ``full = offset + (work + 0.5) / scale - 0.5``.

    ``scale`` is the horizontal one; ``scale_y`` (None: the same) the vertical one. Whole output
    pixels make the two differ by up to half a pixel over the image's height, which one scale for
    both would carry into every point far from the top (0.4 px at the bottom of a 236 px region).
    """

    image: Gray
    offset_x: int
    offset_y: int
    scale: float
    scale_y: float | None = None

    def _scales(self) -> NDArray[np.float64]:
        return np.array([self.scale, self.scale if self.scale_y is None else self.scale_y])

    def to_full(self, pts_work: Points) -> Points:
        p = np.asarray(pts_work, dtype=np.float64).reshape(-1, 2)
        out = (p + 0.5) / self._scales() - 0.5
        out[:, 0] += self.offset_x
        out[:, 1] += self.offset_y
        return out


def work_scale(width_px: int, height_px: int, max_work_px: int) -> float:
    """The reduction (<= 1) bringing a region down to at most ``max_work_px`` pixels."""
    area = width_px * height_px
    if area <= max_work_px:
        return 1.0
    return math.sqrt(max_work_px / area)


def cut(gray: Gray, roi: Roi | None, max_work_px: int) -> WorkImage | None:
    """The ROI (clipped; the whole frame if None), reduced to at most ``max_work_px`` pixels."""
    if gray.ndim != 2:
        raise ValueError(f"expected a grayscale image, got shape {gray.shape}")
    h, w = gray.shape
    r = Roi(0, 0, w, h) if roi is None else roi.clip(w, h)
    if r is None or r.w < 8 or r.h < 8:
        return None
    crop = gray[r.y : r.y + r.h, r.x : r.x + r.w]
    s = work_scale(r.w, r.h, max_work_px)
    if s < 1.0:
        crop, s, s_y = _reduce(crop, s)
        return WorkImage(crop, r.x, r.y, s, s_y)
    return WorkImage(crop, r.x, r.y, s)


def _reduce(crop: Gray, s: float) -> tuple[Gray, float, float]:
    """``crop`` reduced by about ``s`` (< 1); returns it and the exact scales used (x, y).

    INTER_AREA at a non-integer ratio costs ~2.5 ms per source megapixel (a 1.7 MP tracking ROI:
    4 ms, the largest part of a close board's frame); at an integer ratio it is a box average,
    0.1 ms. So: the integer part of the reduction by box average, the rest (a ratio above 1/2,
    where every source pixel still reaches the output) bilinear.
    """
    h, w = crop.shape
    k = max(1, int(1.0 / s))
    if k >= 2:
        w, h = w // k * k, h // k * k  # the box average needs whole blocks: drop < k edge pixels
        crop = cv2.resize(crop[:h, :w], (w // k, h // k), interpolation=cv2.INTER_AREA)
    size = (max(8, round(w * s)), max(8, round(h * s)))
    if size != (crop.shape[1], crop.shape[0]):
        crop = cv2.resize(crop, size, interpolation=cv2.INTER_LINEAR)
    return crop, size[0] / w, size[1] / h


def may_enlarge(whole_frame: bool, work_px: int, max_upscale_work_px: int) -> bool:
    """Whether a board detector retries a miss on the region enlarged 2x: only a small tracking
    ROI (a far board); a large one would cost too much and does not need it."""
    return not whole_frame and 4 * work_px <= max_upscale_work_px


def upscaled(work: WorkImage, factor: int = 2) -> WorkImage:
    """``work`` enlarged ``factor`` times (bilinear), its mapping to the frame kept exact.

    A far, tilted, blurred board's squares are a few px across their short side: the 3 px erosion
    that separates them at their corners then erases them. Enlarging the (small) ROI lets the same
    finder separate them (the detectors do it only for ROIs up to ``max_upscale_work_px / 4``).
    """
    image = cv2.resize(work.image, None, fx=factor, fy=factor, interpolation=cv2.INTER_LINEAR)
    scale_y = None if work.scale_y is None else work.scale_y * factor
    return WorkImage(image, work.offset_x, work.offset_y, work.scale * factor, scale_y)


def diagonal_center(corners_px: Points) -> tuple[float, float]:
    """Intersection of the diagonals of a quadrilateral (TL, TR, BR, BL), shape (4, 2).

    Under perspective this is the image of the square's centre; the centroid of the corners is not.
    """
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    l1 = np.cross(np.append(c[0], 1.0), np.append(c[2], 1.0))
    l2 = np.cross(np.append(c[1], 1.0), np.append(c[3], 1.0))
    p = np.cross(l1, l2)
    if abs(p[2]) < 1e-12:
        m = c.mean(0)
        return float(m[0]), float(m[1])
    return float(p[0] / p[2]), float(p[1] / p[2])


def refine_corners(gray: Gray, pts_px: Points, win_px: int) -> Points:
    """Sub-pixel refinement (cv2.cornerSubPix) of corners at full resolution, shape (n, 2)."""
    pts = np.asarray(pts_px, dtype=np.float32).reshape(-1, 1, 2).copy()
    win = max(2, int(win_px))
    h, w = gray.shape
    ok = (
        (pts[:, 0, 0] > win + 1)
        & (pts[:, 0, 0] < w - win - 2)
        & (pts[:, 0, 1] > win + 1)
        & (pts[:, 0, 1] < h - win - 2)
    )
    if np.any(ok):
        sub = pts[ok].copy()
        cv2.cornerSubPix(gray, sub, (win, win), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        pts[ok] = sub
    return pts.reshape(-1, 2).astype(np.float64)

"""Motion-compensated template matching: the landmark through frames too blurred to detect.

A stabilised gimbal still jitters (the paper measured 2.1 deg pitch and 3.3 deg yaw RMS at
3-10 Hz): that is over 100 deg/s, so a 5 ms exposure smears the landmark by 20-40 px and most
frames carry no detectable chessboard corners. The camera's attitude history knows the rotation
between a sharp frame and a blurred one, and the rotation over the exposure. The matcher keeps a
patch around the last sharp detection, warps it by the rotation-only homography
``H = K R_now^T R_then K^-1`` (a far scene seen from a turning camera), smears it with the
predicted motion blur, and finds it in the new frame by normalised cross-correlation at reduced
scale. What the rotation and the camera's displacement do not explain is the last match's
offset, carried to the next frame as a hint (its rate is not: measured in three paper-field
flights it made the tails of the prediction error worse, not better; see docs/vision.md).

A match is a measurement of where the landmark's centre is, not an estimate from a model: its
position comes from this frame's pixels. It is accepted only when the correlation peak is high,
inside the search window (not on its edge) and clearly above the next-best peak away from it
(a chessboard is periodic; one square off is the failure to guard against).

Pure: numpy and OpenCV on arrays; it never reads the clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from pbvs_companion.messages import TEMPLATE_SUFFIX, Detection
from pbvs_companion.vision.blur import motion_blur_kernel
from pbvs_companion.vision.detector import Gray, Roi

Array = NDArray[np.float64]
__all__ = [
    "TEMPLATE_SUFFIX",
    "FrameMotion",
    "TemplateMatcher",
    "apply_homography",
    "rotated_pixel_motion_px",
    "rotation_homography",
]
# At least this much of the template must be inside the frame.
_MIN_IN_VIEW = 0.6
# ... and at least this much where every shift the search tries keeps it in the frame.
_MIN_SEARCHABLE = 0.4


@dataclass(frozen=True, slots=True)
class FrameMotion:
    """The camera's rotation since the template's frame, in pixels.

    ``H_template_to_frame_px``: 3x3 homography from pixels of the template's frame to pixels of
    this frame (rotation only), None when that rotation is not known. ``blur_px``: the image motion ``(du, dv)`` of the landmark over
    this frame's exposure.
    """

    H_template_to_frame_px: Array | None
    blur_px: tuple[float, float]

    @property
    def blur_length_px(self) -> float:
        return math.hypot(*self.blur_px)


# An image moving down nearly as fast as the rows are read would be drawn stretched without bound;
# no camera turns that fast (0.5: half the readout's own speed).
_MIN_ROW_SCAN_RATIO = 0.5


def rotation_homography(
    K: Array, R_then_nc: Array, R_now_nc: Array, displacement: tuple[Array, float] | None = None
) -> Array:
    """Pixel in the earlier frame -> pixel now: ``K R_now^T R_then K^-1`` for a far scene.

    With ``displacement = (d_ned_m, height_then_m)`` (the camera's move since then, and its height
    above the landmark's level plane then) it is the plane-induced homography instead:
    ``K R_now^T (I - d e_down^T / h) R_then K^-1``. For a ground point X seen along the ray r from
    C1 (height h), X - C2 = lambda (r - d r_down / h) with d = C2 - C1; so the landmark's range and
    perspective change in flight is predicted too, not only the camera's turn.
    """
    M = np.eye(3)
    if displacement is not None:
        d_ned_m, height_then_m = displacement
        M = M - np.outer(np.asarray(d_ned_m, dtype=np.float64), [0.0, 0.0, 1.0]) / float(height_then_m)
    return K @ R_now_nc.T @ M @ R_then_nc @ np.linalg.inv(K)


def rotated_pixel_motion_px(
    intrinsics_px: tuple[float, float, float, float],
    R_mid_nc: Array,
    R_start_nc: Array,
    R_end_nc: Array,
    pixel_px: tuple[float, float],
) -> tuple[float, float]:
    """How far a camera's turn from ``R_start_nc`` to ``R_end_nc`` moves the image of the far point
    seen at ``pixel_px`` under ``R_mid_nc``: :func:`rotation_homography`'s pixel at the end less the
    one at the start, for ``intrinsics_px = (fx, fy, cx, cy)`` (no skew), in floats.

    Twice a frame or more on the event loop (the exposure's smear), where two homographies and
    their products on 3x3 arrays cost ten times the arithmetic. NaN for a point 90 deg off either
    optical axis (it has no image there).
    """
    fx, fy, cx, cy = intrinsics_px
    # The point's direction in NED: R_mid K^-1 (u, v, 1).
    x, y = (pixel_px[0] - cx) / fx, (pixel_px[1] - cy) / fy
    (a, b, c), (d, e, f), (g, h, i) = R_mid_nc.tolist()
    n0, n1, n2 = a * x + b * y + c, d * x + e * y + f, g * x + h * y + i

    def pixel(R_nc: Array) -> tuple[float, float]:
        # K R^T n, then its division by depth.
        (a, b, c), (d, e, f), (g, h, i) = R_nc.tolist()
        c0, c1, c2 = a * n0 + d * n1 + g * n2, b * n0 + e * n1 + h * n2, c * n0 + f * n1 + i * n2
        if c2 == 0.0:
            return math.nan, math.nan
        return fx * c0 / c2 + cx, fy * c1 / c2 + cy

    u0, v0 = pixel(R_start_nc)
    u1, v1 = pixel(R_end_nc)
    return u1 - u0, v1 - v0


def rolling_shutter_shear(velocity_px_s: tuple[float, float], reference_row_px: float, row_time_s: float) -> Array:
    """Pixel of a global-shutter image at ``reference_row_px``'s instant -> pixel of the rolling
    shutter's image, for an image moving at ``velocity_px_s`` (rows ``row_time_s`` apart).

    A point at ``q`` then is at ``q + v t`` later; row ``r`` is exposed ``(r - r_ref) row_time_s``
    later, so it is seen in the row where ``q_v + v_v (r - r_ref) row_time_s = r``: a shear and a
    stretch of rows, exact for a constant image velocity. At the stabilisation jitter's rates
    (about 5000 px/s) a 20-ms readout shears a board 200 rows tall by about 18 px, which no
    template of an unsheared (or differently sheared) view matches.
    """
    shear = float(velocity_px_s[0]) * row_time_s
    stretch = 1.0 / max(1.0 - float(velocity_px_s[1]) * row_time_s, _MIN_ROW_SCAN_RATIO)
    r = float(reference_row_px)
    return np.array(
        [[1.0, shear * stretch, -shear * stretch * r], [0.0, stretch, r * (1.0 - stretch)], [0.0, 0.0, 1.0]]
    )


def apply_homography(H: Array, pts: Array) -> Array:
    """Pixels ``pts`` (shape (n, 2)) through the homography ``H``."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    q = np.hstack([p, np.ones((len(p), 1))]) @ H.T
    return q[:, :2] / q[:, 2:3]


def _subpixel(res: NDArray[np.float32], x: int, y: int) -> tuple[float, float]:
    """Parabolic peak interpolation along each axis."""

    def vertex(a: float, b: float, c: float) -> float:
        d = a - 2.0 * b + c
        return 0.0 if d >= 0 else float(np.clip(0.5 * (a - c) / d, -0.5, 0.5))

    dx = vertex(res[y, x - 1], res[y, x], res[y, x + 1])
    dy = vertex(res[y - 1, x], res[y, x], res[y + 1, x])
    return x + dx, y + dy


@dataclass(frozen=True, slots=True)
class _Template:
    """A sharp view of the landmark and where it stands in the reference frame.

    ``patch`` holds pixels of the frame the view was taken from (``origin_px`` is its top-left
    there); ``H_patch_to_ref_px`` carries them into the reference frame (exposure ``t_ns``),
    identity when that is the same frame. ``center_px``/``corners_px`` are in the reference frame.
    A match can move the reference forward (``carry_forward``) without giving up the sharp pixels.
    """

    t_ns: int
    patch: Gray
    origin_px: tuple[int, int]
    H_patch_to_ref_px: Array
    center_px: tuple[float, float]
    corners_px: Array  # (n, 2)
    marker_id: int | None
    detector: str


# Matching runs at half resolution; a view keeps its board's box grown by 30 % (and 8 px) a side;
# a match counts only where its peak beats the next one by 0.1 in score (0.03 from a score of 0.9).
_SCALE = 0.5
_MARGIN = 0.3
_MIN_PEAK_GAP = 0.1


class TemplateMatcher:
    """Keeps the last sharp view of the landmark and finds it again in blurred frames."""

    def __init__(self, *, search_px: float = 40.0, min_score: float = 0.5, max_age_ns: int = 4_000_000_000) -> None:
        self.search_px = float(search_px)
        self.min_score = float(min_score)
        self.max_age_ns = int(max_age_ns)
        self._template: _Template | None = None
        self._offset_px = (0.0, 0.0)  # match offset at the last hit (what the prediction misses)
        self._misses = 0
        self._last_match_H: Array | None = None  # reference frame -> the last matched frame
        self._last_match_t_ns = 0
        self.last_score = math.nan

    @property
    def template_t_ns(self) -> int | None:
        return None if self._template is None else self._template.t_ns

    @property
    def template_center_px(self) -> tuple[float, float] | None:
        return None if self._template is None else self._template.center_px

    def forget(self) -> None:
        self._template = None
        self._offset_px = (0.0, 0.0)

    def usable(self, t_ns: int) -> bool:
        return self._template is not None and 0 <= t_ns - self._template.t_ns <= self.max_age_ns

    def remember(self, gray: Gray, detection: Detection) -> None:
        """Take a sharp detection's surroundings as the new template."""
        corners = np.asarray(detection.corners_px, dtype=np.float64).reshape(-1, 2)
        box = Roi.bounding(corners)
        pad_x, pad_y = _MARGIN * box.w + 8, _MARGIN * box.h + 8
        roi = Roi(round(box.x - pad_x), round(box.y - pad_y), round(box.w + 2 * pad_x), round(box.h + 2 * pad_y))
        h, w = gray.shape[:2]
        clipped = roi.clip(w, h)
        if clipped is None or clipped.w < 8 or clipped.h < 8:
            return
        patch = gray[clipped.y : clipped.y + clipped.h, clipped.x : clipped.x + clipped.w].copy()
        # The offset is relative to the template's own frame: a fresh template starts at 0.
        self._offset_px = (0.0, 0.0)
        self._misses = 0
        self._template = _Template(
            detection.t_ns,
            patch,
            (clipped.x, clipped.y),
            np.eye(3),
            detection.center_px,
            corners,
            detection.marker_id,
            detection.detector.removesuffix(TEMPLATE_SUFFIX),
        )

    def carry_forward(self, detection: Detection) -> bool:
        """Make the frame of the last match the reference, keeping the template's sharp pixels.

        A template renewed from a smeared frame would carry that smear into every later match
        (and match a sharp frame badly); this keeps the pixels of the sharp view and chains the
        geometry: the homography the match used, plus its measured shift.
        """
        tpl = self._template
        if tpl is None or self._last_match_H is None or detection.t_ns != self._last_match_t_ns:
            return False
        self._template = _Template(
            detection.t_ns,
            tpl.patch,
            tpl.origin_px,
            self._last_match_H @ tpl.H_patch_to_ref_px,
            detection.center_px,
            np.asarray(detection.corners_px, dtype=np.float64).reshape(-1, 2),
            tpl.marker_id,
            tpl.detector,
        )
        self._offset_px = (0.0, 0.0)
        self._misses = 0
        self._last_match_H = None
        return True

    def _search_px(self, misses: int) -> float:
        """After misses the prediction is less sure: search wider (up to five times)."""
        return self.search_px * min(5.0, 1.0 + 0.5 * misses)

    def cost_ms(self) -> float:
        """Estimated cost of one match (2-core x86, one thread; FFT correlation at ``scale``)."""
        if self._template is None:
            return 0.0
        ph, pw = self._template.patch.shape[:2]
        s2 = _SCALE * _SCALE
        search = self._search_px(self._misses)
        window = (pw + 2 * search) * (ph + 2 * search) * s2
        return 0.5 + 6.0 * window / 1e5

    def match(self, gray: Gray, t_ns: int, motion: FrameMotion) -> Detection | None:
        """The landmark in ``gray`` (exposure mid-time ``t_ns``), or None if not found surely."""
        tpl = self._template
        if tpl is None or not self.usable(t_ns) or motion.H_template_to_frame_px is None:
            return None
        H_ref = np.asarray(motion.H_template_to_frame_px, dtype=np.float64)
        # The patch's own pixels to this frame: through the reference frame.
        H = H_ref @ tpl.H_patch_to_ref_px
        hint = self._offset_px
        # Where the template patch lands in this frame, at working scale.
        ph, pw = tpl.patch.shape[:2]
        ox, oy = tpl.origin_px
        patch_quad = np.array([[ox, oy], [ox + pw - 1, oy], [ox + pw - 1, oy + ph - 1], [ox, oy + ph - 1]], float)
        quad_now = apply_homography(H, patch_quad) + hint
        if not np.all(np.isfinite(quad_now)):
            return None
        # The template is the part of the warped patch that is surely inside it: the landmark's box
        # plus part of the margin, minus the smear.
        box_now = apply_homography(H_ref, tpl.corners_px) + hint
        lo, hi = box_now.min(0), box_now.max(0)
        grow = 0.6 * _MARGIN
        blur_half = 0.5 * np.abs(np.asarray(motion.blur_px, dtype=np.float64))
        tlo = lo - grow * (hi - lo) - 4
        thi = hi + grow * (hi - lo) + 4
        qlo, qhi = quad_now.min(0), quad_now.max(0)
        tlo = np.maximum(tlo, qlo + blur_half + 2)
        thi = np.minimum(thi, qhi - blur_half - 2)
        if np.any(thi - tlo < 16):
            return None
        # The jitter often pushes the landmark part way out of the frame: match the part in view,
        # as long as it is most of the template (a sliver would match anything).
        h, w = gray.shape[:2]
        full_area = float(np.prod(thi - tlo))
        tlo = np.maximum(tlo, 2.0)
        thi = np.minimum(thi, np.array([w - 2.0, h - 2.0]))
        if np.any(thi - tlo < 16) or float(np.prod(thi - tlo)) < _MIN_IN_VIEW * full_area:
            return None
        # Where the template reaches the frame's edge the search window cannot go past it: a true
        # peak a few pixels outward would sit on the window's edge and be refused. So the template
        # gives up that much on that side, and every shift searched keeps it in the frame (up to
        # twice the first search's reach: the widest searches, after misses, would leave too little).
        search = self._search_px(self._misses)
        reach = min(search, 2.0 * self.search_px)
        tlo = np.maximum(tlo, 2.0 + reach)
        thi = np.minimum(thi, np.array([w - 2.0 - reach, h - 2.0 - reach]))
        if np.any(thi - tlo < 16) or float(np.prod(thi - tlo)) < _MIN_SEARCHABLE * full_area:
            return None
        s = _SCALE
        tw, th = int(thi[0] - tlo[0]), int(thi[1] - tlo[1])
        self._misses += 1  # until it is found
        if self._misses >= 3:
            # Misses in a row: the hint may come from a poor match; trust the prediction alone.
            self._offset_px = (0.0, 0.0)
        # Patch pixels -> template pixels: shift(-tlo) @ shift(hint) @ H @ shift(origin). Warped at
        # full resolution, then reduced exactly as the search window is (INTER_AREA), so both
        # images sample the scene the same way.
        A = np.array([[1, 0, hint[0] - tlo[0]], [0, 1, hint[1] - tlo[1]], [0, 0, 1]], float) @ H
        A = A @ np.array([[1, 0, ox], [0, 1, oy], [0, 0, 1]], float)
        full = cv2.warpPerspective(tpl.patch, A, (tw, th), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        template = cv2.resize(full, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        kernel = motion_blur_kernel((motion.blur_px[0] * s, motion.blur_px[1] * s))
        if kernel is not None:
            template = cv2.filter2D(template, -1, kernel, borderType=cv2.BORDER_REPLICATE)
        th, tw = template.shape[:2]
        if tw < 8 or th < 8:
            return None
        # The search window in this frame, at working scale.
        x0, y0 = math.floor(tlo[0] - search), math.floor(tlo[1] - search)
        x1, y1 = math.ceil(thi[0] + search), math.ceil(thi[1] + search)
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
        window = cv2.resize(gray[y0:y1, x0:x1], None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        if window.shape[0] <= th + 2 or window.shape[1] <= tw + 2:
            return None
        if float(template.std()) < 4.0:
            return None  # nothing to correlate on
        res = cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED)
        _, best, _, (bx, by) = cv2.minMaxLoc(res)
        self.last_score = float(best)
        if best < self.min_score or not (0 < bx < res.shape[1] - 1 and 0 < by < res.shape[0] - 1):
            return None
        if not self._peak_is_unique(res, bx, by, best, motion.blur_length_px):
            return None
        self._misses = 0
        px, py = _subpixel(res, bx, by)
        # Template top-left sits at window (px, py): back to full-resolution frame pixels.
        # Both reduced images start at their own top-left pixel, so the half-pixel terms cancel.
        shift = (x0 + px / s - tlo[0], y0 + py / s - tlo[1])
        center = apply_homography(H_ref, np.array([tpl.center_px]))[0] + hint + shift
        corners = apply_homography(H_ref, tpl.corners_px) + hint + shift
        move = (hint[0] + shift[0], hint[1] + shift[1])
        self._last_match_H = np.array([[1.0, 0.0, move[0]], [0.0, 1.0, move[1]], [0.0, 0.0, 1.0]]) @ H_ref
        self._last_match_t_ns = t_ns
        # The next search starts from this hit's offset from the prediction.
        self._offset_px = move
        return Detection(
            t_ns=t_ns,
            center_px=(float(center[0]), float(center[1])),
            corners_px=tuple((float(u), float(v)) for u, v in corners),
            marker_id=tpl.marker_id,
            quality=float(best),
            detector=tpl.detector + TEMPLATE_SUFFIX,
        )

    def _peak_is_unique(self, res: NDArray[np.float32], bx: int, by: int, best: float, blur_px: float) -> bool:
        """No second peak nearly as high away from the main one (a chessboard shifted one square).

        The main peak is as wide as about half a square plus the smear, so that much around it is
        not a second peak.
        """
        corners = self._template.corners_px if self._template is not None else np.zeros((1, 2))
        side_px = max(float(np.ptp(corners[:, 0])), float(np.ptp(corners[:, 1])), 1.0)
        exclude = max(2, round((0.5 * side_px / 10.0 + 0.5 * blur_px) * _SCALE))
        masked = res.copy()
        masked[max(0, by - exclude) : by + exclude + 1, max(0, bx - exclude) : bx + exclude + 1] = -1.0
        gap = best - float(masked.max())
        # A near-perfect peak only needs to stand clear of the rest; a middling one by a margin.
        return gap >= (0.03 if best >= 0.9 else _MIN_PEAK_GAP)

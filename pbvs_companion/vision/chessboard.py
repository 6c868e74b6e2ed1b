"""Chessboard detector: the board located at reduced scale, inner corners refined at full resolution.

The lattice finder (:mod:`pbvs_companion.vision.lattice`) locates the board; ``cv2.cornerSubPix``
(``refine="subpix"``) or ``cv2.findChessboardCornersSB`` (``"sb"``) refines the corners, and the
centre is the board's through their homography. Why never ``cv2.findChessboardCorners``: docs/vision.md.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

from pbvs_companion.messages import Detection
from pbvs_companion.vision.detector import Gray, Roi, WorkImage, cut
from pbvs_companion.vision.lattice import BoardLocator, inner_corners, order_image_corners, outer_corners

# Beside the lattice search's cost (tools/vision_bench.py, 2-core x86, one thread, p99 with margin).
_COST_FIXED_MS = 0.8
_COST_SB_MS = 60.0
_MAX_LOST_CORNERS_FRACTION = 0.25
# A refined board's squares must alternate: this much grey-level contrast, this share on the right side.
_MIN_SQUARE_CONTRAST = 20.0
_MIN_SQUARES_RIGHT = 0.9
# Refining from a prediction: each corner starts this many windows either side of it (on both
# axes), the two ends must be this close for the corner to count as measured, and at most this
# share of the corners may be unmeasured. On 61 of paper-field's far frames (smear <= 10 px) the
# range is then within 0.39 % rms (1.1 % max) on the half refined; the prediction was 1.2 % rms.
_START_SHIFT_WINDOWS = 0.25
_MAX_START_DISAGREEMENT_PX = 0.3
_MAX_UNMEASURED_FRACTION = 0.5
_SB_SQUARE_PX = 12.0  # SB works on the ROI reduced to about this many pixels per square


class ChessboardDetector(BoardLocator):
    """Finds a chessboard of ``pattern`` inner corners (OpenCV's patternSize, e.g. (8, 6))."""

    fixed_cost_ms = _COST_FIXED_MS

    def __init__(
        self,
        pattern: tuple[int, int] = (8, 6),
        *,
        refine: Literal["subpix", "sb"] = "subpix",
        max_work_px: int = 1_000_000,
        max_roi_work_px: int = 700_000,
        max_upscale_work_px: int = 400_000,
        cpu_factor: float = 1.0,
    ) -> None:
        super().__init__(
            pattern,
            max_work_px=max_work_px,
            max_roi_work_px=max_roi_work_px,
            max_upscale_work_px=max_upscale_work_px,
            cpu_factor=cpu_factor,
        )
        self.name = "chessboard" if refine == "subpix" else "chessboard_sb"
        self.refine = refine
        self.refine_cost_ms = _COST_SB_MS if refine == "sb" else 0.0

    def detect(self, gray: Gray, roi: Roi | None, t_ns: int) -> list[Detection]:
        board = self.locate(gray, roi)
        if board is None:
            return []
        guess = board.to_full(inner_corners(self.cols, self.rows))
        square_px = board.square_px
        corners = self._sb(gray, guess, square_px) if self.refine == "sb" else self._subpix(gray, guess, square_px)
        if corners is None:
            return []
        # A corner the refinement lost (NaN) is left out of the homography; the rest fix it.
        fitted = self._fit_grid(corners, square_px)
        return [] if fitted is None else [self._detection(fitted, t_ns)]

    def _detection(self, fitted: tuple[float, np.ndarray], t_ns: int) -> Detection:
        """The board's centre and outer corners through the fitted homography."""
        misfit, H = fitted
        pts = cv2.perspectiveTransform(
            np.vstack([[[self.cols / 2.0, self.rows / 2.0]], outer_corners(self.cols, self.rows)]).reshape(-1, 1, 2), H
        ).reshape(-1, 2)
        return self.board_detection(t_ns, pts[0], pts[1:], float(np.clip(1.0 - misfit, 0.0, 1.0)))

    def refine_from(self, gray: Gray, corners_px: np.ndarray, t_ns: int) -> Detection | None:
        """The board's inner corners measured in ``gray`` from its predicted outer corners, or None.

        Where the lattice finder cannot see the board (a far, tilted board smeared by a few pixels
        merges its squares' contours), a template match still puts the board within a pixel or
        so. ``cornerSubPix`` started there measures every inner corner of this frame, and with
        them the board's apparent size (its range), which a match alone does not: a linear smear
        centred on the exposure keeps an X-corner's point symmetry, so a corner stays where it is.
        Each corner is refined from two starts on either side of the prediction; only where both
        converge to one point was it measured (on a texture with no corner, or a smear that hides
        it, each start stays where it began). Which side of the quad is the board's long side is
        not known from four points: both are tried, and a board is taken only where its squares
        really alternate dark and light.
        """
        quad = order_image_corners(np.asarray(corners_px, dtype=np.float64).reshape(4, 2))
        board_quad = outer_corners(self.cols, self.rows)
        board = inner_corners(self.cols, self.rows)
        best: tuple[float, tuple[float, np.ndarray]] | None = None
        for turn in (0, 1):
            H_guess = cv2.getPerspectiveTransform(
                np.roll(board_quad, turn, axis=0).astype(np.float32), quad.astype(np.float32)
            )
            guess = cv2.perspectiveTransform(board.reshape(-1, 1, 2), H_guess).reshape(-1, 2)
            if not np.all(np.isfinite(guess)):
                continue
            square_px = _local_square_px(guess, self.pattern)
            corners = self._converged(gray, guess, square_px)
            if corners is None:
                continue
            fitted = self._fit_grid(corners, square_px)
            if fitted is None:
                continue
            alternation = self._squares_alternate(gray, fitted[1])
            if alternation is not None and (best is None or alternation > best[0]):
                best = (alternation, fitted)
        return None if best is None else self._detection(best[1], t_ns)

    def _converged(self, gray: Gray, guess: np.ndarray, square_px: float) -> np.ndarray | None:
        """Corners refined from two starts either side of ``guess``; NaN where they disagree."""
        win = _subpix_window(guess, self.pattern, square_px)
        shift = np.full(2, _START_SHIFT_WINDOWS * win)
        a = self._subpix(gray, guess, square_px, start_px=guess + shift, max_lost=_MAX_UNMEASURED_FRACTION)
        b = self._subpix(gray, guess, square_px, start_px=guess - shift, max_lost=_MAX_UNMEASURED_FRACTION)
        if a is None or b is None:
            return None
        out = 0.5 * (a + b)
        apart = ~(np.linalg.norm(a - b, axis=1) <= _MAX_START_DISAGREEMENT_PX)  # NaN counts as apart
        if apart.sum() > _MAX_UNMEASURED_FRACTION * len(out):
            return None
        out[apart] = np.nan
        return out

    def _squares_alternate(self, gray: Gray, H: np.ndarray) -> float | None:
        """How clearly the squares' centres through ``H`` alternate dark and light, or None if not.

        The score is the contrast (grey levels) between the two colours' mean; None when it is
        below ``_MIN_SQUARE_CONTRAST``, when fewer than ``_MIN_SQUARES_RIGHT`` of the squares are
        on their colour's side of the middle, or when an edge row or column does not alternate.
        """
        jj, ii = np.mgrid[0 : self.rows, 0 : self.cols]
        centres = np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], 1).astype(np.float64)
        pts = cv2.perspectiveTransform(centres.reshape(-1, 1, 2), H).reshape(-1, 1, 2).astype(np.float32)
        values = cv2.remap(gray, pts[..., 0], pts[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        values = values.ravel().astype(np.float64)
        odd = ((ii + jj).ravel() % 2).astype(bool)
        mean_even, mean_odd = float(values[~odd].mean()), float(values[odd].mean())
        contrast = abs(mean_even - mean_odd)
        if contrast < _MIN_SQUARE_CONTRAST:
            return None
        mid = 0.5 * (mean_even + mean_odd)
        on_side = ((values > mid) == (odd if mean_odd > mean_even else ~odd)).reshape(self.rows, self.cols)
        if float(on_side.mean()) < _MIN_SQUARES_RIGHT:
            return None
        # A grid one square off the board still alternates over all but its outer row, which lies
        # on the margin: every edge row and column must alternate too (one miss allowed in each).
        edges = (on_side[0], on_side[-1], on_side[:, 0], on_side[:, -1])
        return contrast if all(int((~edge).sum()) <= 1 for edge in edges) else None

    def _fit_grid(self, corners: np.ndarray, square_px: float) -> tuple[float, np.ndarray] | None:
        """The refined corners' homography and its misfit (rms over the limit), or None if not one grid."""
        good = np.all(np.isfinite(corners), axis=1)
        board = inner_corners(self.cols, self.rows)[good]
        H, _ = cv2.findHomography(board, corners[good], 0)
        if H is None:
            return None
        proj = cv2.perspectiveTransform(board.reshape(-1, 1, 2), H).reshape(-1, 2)
        rms = float(np.sqrt(np.mean(np.sum((proj - corners[good]) ** 2, axis=1))))
        limit = 0.1 * square_px + 0.5
        if rms > limit:
            return None  # the corners do not form one plane grid: a false lattice or a bad refinement
        return rms / limit, H

    def _subpix(
        self,
        gray: Gray,
        guess: np.ndarray,
        square_px: float,
        start_px: np.ndarray | None = None,
        max_lost: float = _MAX_LOST_CORNERS_FRACTION,
    ) -> np.ndarray | None:
        win = _subpix_window(guess, self.pattern, square_px)
        start = guess if start_px is None else start_px
        h, w = gray.shape
        if np.any(start < win + 1) or np.any(start[:, 0] > w - win - 2) or np.any(start[:, 1] > h - win - 2):
            return None
        pts = start.astype(np.float32).reshape(-1, 1, 2)
        cv2.cornerSubPix(gray, pts, (win, win), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        out = pts.reshape(-1, 2).astype(np.float64)
        # A corner that ran off (blur smeared its neighbourhood into the next square) is dropped,
        # not the board: on a far, tilted board one or two of the 48 do, while the rest and the
        # lattice agree to hundredths of a pixel. Too many gone and the lattice itself is suspect.
        lost = np.linalg.norm(out - guess, axis=1) > max(2.0, 0.5 * win)
        if lost.sum() > max_lost * len(out):
            return None
        out[lost] = np.nan
        return out

    def _sb(self, gray: Gray, guess: np.ndarray, square_px: float) -> np.ndarray | None:
        roi = Roi.bounding(guess)
        pad = 1.6 * square_px
        roi = Roi(round(roi.x - pad), round(roi.y - pad), round(roi.w + 2 * pad), round(roi.h + 2 * pad))
        scale = min(1.0, _SB_SQUARE_PX / max(square_px, 1e-6))
        work = cut(gray, roi, max(64, int(roi.area_px * scale * scale)))
        if work is None:
            return None
        ok, corners = cv2.findChessboardCornersSB(work.image, self.pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            return None
        full = WorkImage.to_full(work, corners.reshape(-1, 2))
        # SB may start from any corner: put its points in the lattice's order for the homography.
        ordered = _match_order(full, guess)
        if ordered is None or work.scale >= 1.0:
            return ordered
        return self._subpix(gray, ordered, square_px)


def _subpix_window(guess: np.ndarray, pattern: tuple[int, int], square_px: float) -> int:
    """cornerSubPix's half-window: inside one square, a third of the (foreshortened) square at most."""
    return int(np.clip(0.3 * min(square_px, _local_square_px(guess, pattern)), 2, 12))


def _local_square_px(guess: np.ndarray, pattern: tuple[int, int]) -> float:
    g = guess.reshape(pattern[1], pattern[0], 2)
    dx = np.linalg.norm(np.diff(g, axis=1), axis=2).min()
    dy = np.linalg.norm(np.diff(g, axis=0), axis=2).min()
    return float(min(dx, dy))


def _match_order(pts: np.ndarray, ref: np.ndarray) -> np.ndarray | None:
    """Reorder ``pts`` to the order of ``ref`` by nearest neighbour (both shape (n, 2))."""
    d = np.linalg.norm(ref[:, None, :] - pts[None, :, :], axis=2)
    j = np.argmin(d, axis=1)
    if len(set(j.tolist())) != len(ref):
        return None
    return pts[j]

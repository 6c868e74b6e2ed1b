"""The paper's own detector (section 3.2): adaptive threshold, dilate, contour filter, centre."""

from __future__ import annotations

import numpy as np

from pbvs_companion.messages import Detection
from pbvs_companion.vision.detector import Gray, Roi, cut, may_enlarge
from pbvs_companion.vision.lattice import board_points, locate_board_in, order_image_corners, outer_corners

# Cost model (tools/vision_bench.py, 2-core x86, one thread, p99 with margin).
_COST_FIXED_MS = 0.3
_COST_MS_PER_MPX = 12.0  # includes the second pass on a miss
_COST_MS_PER_MPX_RESIZE = 0.6  # box average by an integer ratio, then bilinear (detector.cut)


class ContourDetector:
    """Finds a chessboard of ``pattern`` inner corners (OpenCV's patternSize) by its dark squares.

    The centre comes from a homography fitted to the squares' centroids, so perspective does not
    bias it. Regions above ``max_work_px`` are reduced first (acquisition at reduced scale).
    """

    def __init__(
        self,
        pattern: tuple[int, int] = (8, 6),
        *,
        max_work_px: int = 1_000_000,
        max_roi_work_px: int = 700_000,
        max_upscale_work_px: int = 400_000,
        cpu_factor: float = 1.0,
    ) -> None:
        self.name = "contour"
        self.cols, self.rows = pattern[0] + 1, pattern[1] + 1  # squares
        self.max_work_px = int(max_work_px)
        self.max_roi_work_px = int(max_roi_work_px)
        self.max_upscale_work_px = int(max_upscale_work_px)
        self.cpu_factor = float(cpu_factor)

    def cost_ms(self, width_px: int, height_px: int) -> float:
        area = width_px * height_px
        cap = self._cap(area >= 1_500_000)
        work = min(area, cap)
        resize = _COST_MS_PER_MPX_RESIZE * area / 1e6 if area > cap else 0.0
        if may_enlarge(area >= 1_500_000, work, self.max_upscale_work_px):
            resize += _COST_MS_PER_MPX * 4 * work / 1e6  # the enlarged retry on a miss
        return self.cpu_factor * (_COST_FIXED_MS + _COST_MS_PER_MPX * work / 1e6 + resize)

    def _cap(self, whole_frame: bool) -> int:
        # The whole frame is an acquisition (reduced scale); a smaller region is a tracking ROI.
        return self.max_work_px if whole_frame else self.max_roi_work_px

    def detect(self, gray: Gray, roi: Roi | None, t_ns: int) -> list[Detection]:
        work = cut(gray, roi, self._cap(roi is None))
        if work is None:
            return []
        enlarge = may_enlarge(roi is None, work.image.size, self.max_upscale_work_px)
        fit, work = locate_board_in(work, self.cols, self.rows, enlarge=enlarge)
        if fit is None:
            return []
        corners = work.to_full(board_points(fit, outer_corners(self.cols, self.rows)))
        center = work.to_full(board_points(fit, np.array([[self.cols / 2.0, self.rows / 2.0]])))[0]
        quality = float(np.clip(1.0 - fit.rms_px / (0.2 * fit.square_px + 0.5), 0.0, 1.0))
        return [
            Detection(
                t_ns=t_ns,
                center_px=(float(center[0]), float(center[1])),
                corners_px=tuple((float(u), float(v)) for u, v in order_image_corners(corners)),
                marker_id=None,
                quality=quality,
                detector=self.name,
            )
        ]


__all__ = ["ContourDetector"]

"""The paper's own detector (section 3.2): adaptive threshold, dilate, contour filter, centre (docs/vision.md)."""

from __future__ import annotations

import numpy as np

from pbvs_companion.messages import Detection
from pbvs_companion.vision.detector import Gray, Roi
from pbvs_companion.vision.lattice import BoardLocator, outer_corners


class ContourDetector(BoardLocator):
    """Finds a chessboard of ``pattern`` inner corners (OpenCV's patternSize) by its dark squares.

    The centre comes from a homography fitted to the squares' centroids, so perspective does not
    bias it. Regions above ``max_work_px`` are reduced first (acquisition at reduced scale).
    """

    name = "contour"
    fixed_cost_ms = 0.3  # beside the lattice search's (tools/vision_bench.py, p99 with margin)

    def detect(self, gray: Gray, roi: Roi | None, t_ns: int) -> list[Detection]:
        board = self.locate(gray, roi)
        if board is None:
            return []
        corners = board.to_full(outer_corners(self.cols, self.rows))
        center = board.to_full(np.array([[self.cols / 2.0, self.rows / 2.0]]))[0]
        fit = board.fit  # its misfit against its square size, both in the work image's pixels
        quality = float(np.clip(1.0 - fit.rms_px / (0.2 * fit.square_px + 0.5), 0.0, 1.0))
        return [self.board_detection(t_ns, center, corners, quality)]


__all__ = ["ContourDetector"]

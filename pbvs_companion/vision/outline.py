"""Sub-pixel outline of a dark quadrilateral on a light surround (an ArUco marker's black border).

OpenCV's ArUco corners (CORNER_REFINE_CONTOUR) are line fits to the thresholded contour, whose
points are the centres of the boundary pixels *inside* the black region: every edge comes out
about half a pixel (more with a one-module threshold window) inside the true one. The centre is
unbiased, but the marker looks 1 px smaller, i.e. 1 % further away at 110 px: 0.18 m of range at
18 m, which the height filter takes from the PnP range. Here each side is found again as the 50 %
grey crossing along its normal, sampled at sub-pixel steps, and the corners are the intersections
of the fitted lines. The crossing of a linearly blurred edge is its mid-exposure position, so the
fit holds under motion blur as the contour fit does.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

# Profile half-length across an edge, as a fraction of a module: the black border and the white
# margin are each one module wide, so the profile stays on them.
_HALF_PROFILE_MODULES = 0.45
_MIN_HALF_PX, _MAX_HALF_PX = 1.5, 8.0
_STEP_PX = 0.25
# Samples along a side avoid its ends (the corners' neighbourhood belongs to two edges).
_SIDE_FROM, _SIDE_TO = 0.12, 0.88
_MIN_CONTRAST = 20.0  # grey levels between the two sides of an edge sample
_MIN_SAMPLES = 4
_MIN_SIDE_PX = 8.0


def refine_outline(
    gray: NDArray[np.uint8], corners_px: NDArray[np.float64], module_px: float, max_shift_px: float = 2.0
) -> NDArray[np.float64]:
    """The quad's corners (shape (4, 2), any winding) moved onto its sub-pixel edges; unchanged if unsure.

    ``module_px`` is the size of one marker module (bit) in pixels; a corner that would move by
    more than ``max_shift_px`` means the fit failed (occlusion, the image edge), and the input is
    returned.
    """
    quad = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    centre = quad.mean(axis=0)
    half = float(np.clip(_HALF_PROFILE_MODULES * module_px, _MIN_HALF_PX, _MAX_HALF_PX))
    steps = np.arange(-half, half + 1e-9, _STEP_PX)
    third = max(1, len(steps) // 3)
    height, width = gray.shape[:2]
    # Only the marker's surroundings, as float: converting a whole 1080p frame cost ~3 ms a call.
    crop_x0 = max(0, int(np.floor(quad[:, 0].min() - half - 2)))
    crop_y0 = max(0, int(np.floor(quad[:, 1].min() - half - 2)))
    crop_x1 = min(width, int(np.ceil(quad[:, 0].max() + half + 3)))
    crop_y1 = min(height, int(np.ceil(quad[:, 1].max() + half + 3)))
    if crop_x1 - crop_x0 < 2 or crop_y1 - crop_y0 < 2:
        return quad
    image = gray[crop_y0:crop_y1, crop_x0:crop_x1].astype(np.float32)
    lines = []
    for k in range(4):
        a, b = quad[k], quad[(k + 1) % 4]
        length = float(np.linalg.norm(b - a))
        if length < _MIN_SIDE_PX:
            return quad
        d = (b - a) / length
        normal = np.array([d[1], -d[0]])
        if float(normal @ ((a + b) / 2.0 - centre)) < 0.0:
            normal = -normal  # outward: from the black border to the white margin
        fractions = np.linspace(_SIDE_FROM, _SIDE_TO, max(8, int(length / 2.0)))
        base = a[None, :] + fractions[:, None] * (b - a)[None, :]
        pts = base[:, None, :] + steps[None, :, None] * normal[None, None, :]
        if (
            pts[..., 0].min() < 0
            or pts[..., 1].min() < 0
            or pts[..., 0].max() > width - 1
            or pts[..., 1].max() > height - 1
        ):
            return quad
        profiles = cv2.remap(
            image,
            (pts[..., 0] - crop_x0).astype(np.float32),
            (pts[..., 1] - crop_y0).astype(np.float32),
            cv2.INTER_LINEAR,
        )
        inside = profiles[:, :third].mean(axis=1)
        outside = profiles[:, -third:].mean(axis=1)
        # Every sample at once: the first step at or above the mid grey is the 50 % crossing.
        mid = 0.5 * (inside + outside)
        above = profiles >= mid[:, None]
        j = np.argmax(above, axis=1)
        ok = ((outside - inside) >= _MIN_CONTRAST) & above.any(axis=1) & (j > 0)
        if int(ok.sum()) < _MIN_SAMPLES:
            return quad
        rows_ok = np.flatnonzero(ok)
        j = j[rows_ok]
        p0 = profiles[rows_ok, j - 1].astype(np.float64)
        p1 = profiles[rows_ok, j].astype(np.float64)
        t = steps[j - 1] + (mid[rows_ok] - p0) / (p1 - p0) * _STEP_PX
        found = base[rows_ok] + t[:, None] * normal[None, :]
        vx, vy, x0, y0 = cv2.fitLine(np.asarray(found, dtype=np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        lines.append(np.cross([x0, y0, 1.0], [x0 + vx, y0 + vy, 1.0]))
    out = np.empty((4, 2))
    for k in range(4):
        # Corner k joins side k-1 (from corner k-1) and side k (to corner k+1).
        p = np.cross(lines[k - 1], lines[k])
        if abs(p[2]) < 1e-12:
            return quad
        out[k] = p[:2] / p[2]
    if float(np.max(np.linalg.norm(out - quad, axis=1))) > max_shift_px:
        return quad
    return out


__all__ = ["refine_outline"]

"""Sub-pixel outline of a dark quadrilateral on a light surround (an ArUco marker's black border).

Each side is found again as the 50 % grey crossing along its normal and the corners are the
fitted lines' intersections: OpenCV's contour corners sit half a pixel inside (docs/vision.md).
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
# Samples per side, one per this many pixels of side within bounds: the fit's error falls as
# 1/sqrt(n), its cost rises with n.
_PX_PER_SAMPLE = 2.0
_MIN_SAMPLES_PER_SIDE, _MAX_SAMPLES_PER_SIDE = 8, 400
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
    half = float(np.clip(_HALF_PROFILE_MODULES * module_px, _MIN_HALF_PX, _MAX_HALF_PX))
    steps = np.arange(-half, half + 1e-9, _STEP_PX)
    third = max(1, len(steps) // 3)
    height, width = gray.shape[:2]
    ends = np.roll(quad, -1, axis=0)
    sides = ends - quad
    lengths = np.linalg.norm(sides, axis=1)
    if float(lengths.min()) < _MIN_SIDE_PX:
        return quad
    along = sides / lengths[:, None]
    normals = np.stack([along[:, 1], -along[:, 0]], axis=1)
    outward = np.einsum("ij,ij->i", normals, (quad + ends) / 2.0 - quad.mean(axis=0))
    normals[outward < 0.0] *= -1.0  # outward: from the black border to the white margin
    # All four sides in one remap (per-side numpy calls cost more than the sampling itself).
    per_side = int(np.clip(lengths.mean() / _PX_PER_SAMPLE, _MIN_SAMPLES_PER_SIDE, _MAX_SAMPLES_PER_SIDE))
    fractions = np.linspace(_SIDE_FROM, _SIDE_TO, per_side)
    base = quad[:, None, :] + fractions[None, :, None] * sides[:, None, :]  # (4, n, 2)
    pts = base[:, :, None, :] + steps[None, None, :, None] * normals[:, None, None, :]  # (4, n, m, 2)
    flat = pts.reshape(-1, len(steps), 2)
    # Every sample lies within ``half`` of the quad's sides.
    lo = quad.min(axis=0) - half
    hi = quad.max(axis=0) + half
    if lo[0] < 0 or lo[1] < 0 or hi[0] > width - 1 or hi[1] > height - 1:
        return quad
    # Only the marker's surroundings, as float: converting a whole 1080p frame cost ~3 ms a call.
    x0, y0 = int(lo[0]), int(lo[1])
    x1, y1 = min(width, int(hi[0]) + 2), min(height, int(hi[1]) + 2)
    image = gray[y0:y1, x0:x1].astype(np.float32)
    profiles = cv2.remap(
        image, (flat[..., 0] - x0).astype(np.float32), (flat[..., 1] - y0).astype(np.float32), cv2.INTER_LINEAR
    )
    inside = profiles[:, :third].mean(axis=1)
    outside = profiles[:, -third:].mean(axis=1)
    # The first step at or above the mid grey is the 50 % crossing.
    mid = 0.5 * (inside + outside)
    above = profiles >= mid[:, None]
    j = np.argmax(above, axis=1)
    ok = ((outside - inside) >= _MIN_CONTRAST) & above.any(axis=1) & (j > 0)
    jj = np.maximum(j, 1)
    rows = np.arange(len(j))
    p0 = profiles[rows, jj - 1].astype(np.float64)
    p1 = profiles[rows, jj].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = steps[jj - 1] + (mid - p0) / (p1 - p0) * _STEP_PX
    found = base.reshape(-1, 2) + t[:, None] * np.repeat(normals, per_side, axis=0)
    ok = ok.reshape(4, per_side)
    found = found.reshape(4, per_side, 2)
    lines = []
    for k in range(4):
        if int(ok[k].sum()) < _MIN_SAMPLES:
            return quad
        vx, vy, px, py = cv2.fitLine(found[k][ok[k]].astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        # The homogeneous line through (px, py) along (vx, vy).
        lines.append((float(vy), float(-vx), float(vx * py - vy * px)))
    out = np.empty((4, 2))
    for k in range(4):
        # Corner k joins side k-1 (from corner k-1) and side k (to corner k+1).
        (a0, b0, c0), (a1, b1, c1) = lines[k - 1], lines[k]
        w = a0 * b1 - b0 * a1
        if abs(w) < 1e-12:
            return quad
        out[k] = ((b0 * c1 - c0 * b1) / w, (c0 * a1 - a0 * c1) / w)
    if float(np.max(np.linalg.norm(out - quad, axis=1))) > max_shift_px:
        return quad
    return out


__all__ = ["refine_outline"]

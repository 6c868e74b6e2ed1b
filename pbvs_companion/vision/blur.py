"""Motion blur as a linear kernel: what the template matcher smears its template with, and the renderer its frames.

See docs/vision.md (template matching, the renderer).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def motion_blur_kernel(motion_px: tuple[float, float]) -> NDArray[np.float32] | None:
    """A unit-sum linear kernel along the pixel motion ``(du, dv)`` over the exposure, centred."""
    du, dv = float(motion_px[0]), float(motion_px[1])
    length = math.hypot(du, dv)
    if length < 0.5:
        return None
    half = math.ceil(max(abs(du), abs(dv)) / 2.0) + 1
    size = 2 * half + 1
    k = np.zeros((size, size), np.float32)
    n = max(2, math.ceil(length * 4))
    for t in np.linspace(-0.5, 0.5, n):
        x, y = half + t * du, half + t * dv
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    return k / k.sum()

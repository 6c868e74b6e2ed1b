"""Pinhole camera with OpenCV's radial-tangential distortion, in pure numpy.

Pixels follow OpenCV ((0, 0) is the centre of the top-left pixel, v down); normalised coordinates
are ``x = X/Z``, ``y = Y/Z`` in the camera frame (docs/conventions.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.errors import InputError

# OpenCV's cv::undistortPoints uses a fixed number of fixed-point iterations; 20 reaches 1e-9 px
# for any lens whose distortion is invertible over the image.
_UNDISTORT_ITERATIONS = 20


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Focal lengths and principal point in pixels, OpenCV distortion (k1, k2, p1, p2, k3)."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (self.fx_px > 0.0 and self.fy_px > 0.0):
            raise InputError("focal lengths must be positive")

    @property
    def has_distortion(self) -> bool:
        return any(self.distortion)


def _distort(x: float, y: float, distortion: tuple[float, float, float, float, float]) -> tuple[float, float]:
    k1, k2, p1, p2, k3 = distortion
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd


def normalize_pixel(u_px: float, v_px: float, intrinsics: Intrinsics) -> tuple[float, float]:
    """Undistorted normalized coordinates of a raw pixel (inverse of :func:`project_point`)."""
    xd = (u_px - intrinsics.cx_px) / intrinsics.fx_px
    yd = (v_px - intrinsics.cy_px) / intrinsics.fy_px
    if not intrinsics.has_distortion:
        return xd, yd
    k1, k2, p1, p2, k3 = intrinsics.distortion
    x, y = xd, yd
    for _ in range(_UNDISTORT_ITERATIONS):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        x = (xd - dx) / radial
        y = (yd - dy) / radial
    return x, y


def project_point(p_cam_m: NDArray[np.float64], intrinsics: Intrinsics) -> tuple[float, float]:
    """Raw (distorted) pixel of a point given in the camera frame, shape (3,); Eq. 12 plus distortion."""
    if p_cam_m[2] <= 0.0:
        raise InputError("point is behind the camera")
    x = float(p_cam_m[0] / p_cam_m[2])
    y = float(p_cam_m[1] / p_cam_m[2])
    if intrinsics.has_distortion:
        x, y = _distort(x, y, intrinsics.distortion)
    return intrinsics.fx_px * x + intrinsics.cx_px, intrinsics.fy_px * y + intrinsics.cy_px

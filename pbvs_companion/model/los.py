"""The exact line-of-sight solve: the ray through the detected pixel, to NED, met with the landmark plane.

The paper's ``s = dH tan(theta)`` (section 2.2.2) is its on-axis special case; the lever arm is
Eq. 11's ``b_p2`` (docs/model.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.errors import GeometryError

# A ray closer to the horizon than this never meets the plane within any range we could use
# (1e-6 of depth per metre of range = a million times the height).
_MIN_RAY_DOWN = 1e-6


@dataclass(frozen=True, slots=True)
class LineOfSight:
    """UAV body origin relative to the landmark, in the local level frame at the UAV.

    ``jacobian_ne`` is d(north_m, east_m)/d(roll, tilt, azimuth, height, x_norm, y_norm), shape
    (2, 6).
    """

    north_m: float
    east_m: float
    down_m: float
    ground_range_m: float
    azimuth_to_landmark_rad: float
    jacobian_ne: NDArray[np.float64]


def solve_line_of_sight(
    roll_rad: float,
    tilt_rad: float,
    azimuth_rad: float,
    height_above_landmark_m: float,
    *,
    normalized_xy: tuple[float, float] = (0.0, 0.0),
    lever_arm_body_m: tuple[float, float, float] | NDArray[np.float64] = (0.0, 0.0, 0.0),
    R_nb: NDArray[np.float64] | None = None,
) -> LineOfSight:
    """Intersect the ray through ``normalized_xy`` with the plane ``height_above_landmark_m`` below the camera.

    Angles are the camera's (model.rotation), azimuth against *true* north. Raises GeometryError
    when the ray points at or above the horizon, or the height is not positive.
    """
    if not height_above_landmark_m > 0.0:
        raise GeometryError("the camera must be above the landmark plane (height > 0)")
    # R_nc = Rz(psi) Ry(theta) R_NADIR Rz(phi) (model.rotation) applied to the ray [x, y, 1],
    # written out in scalars: a solve runs per frame and numpy's per-call overhead on 3-vectors
    # would dominate it.
    x, y = normalized_xy
    cphi, sphi = math.cos(roll_rad), math.sin(roll_rad)
    cth, sth = math.cos(tilt_rad), math.sin(tilt_rad)
    cpsi, spsi = math.cos(azimuth_rad), math.sin(azimuth_rad)

    def turn(a: float, b: float, c: float) -> tuple[float, float, float]:
        """Rz(psi) @ Ry(theta) @ (a, b, c)."""
        w0 = cth * a + sth * c
        w2 = -sth * a + cth * c
        return cpsi * w0 - spsi * b, spsi * w0 + cpsi * b, w2

    q0 = -sphi * x - cphi * y
    q1 = cphi * x - sphi * y
    r0, r1, r2 = turn(q0, q1, 1.0)
    if r2 < _MIN_RAY_DOWN:
        raise GeometryError("the line of sight never meets the landmark plane (it points at or above the horizon)")

    # Camera = landmark - t * ray with t = dH / ray_down (Eq. 11, cz3 = dH / cos(theta) on the axis).
    h = height_above_landmark_m
    camera_n = -h * r0 / r2
    camera_e = -h * r1 / r2

    if R_nb is not None:
        lever_n = R_nb @ np.asarray(lever_arm_body_m, dtype=float)
    else:
        lever_n = np.asarray(lever_arm_body_m, dtype=float)

    # d(ray)/d(roll, tilt, azimuth, x, y); then d(camera_ne)/dp = -dH (dray_h r2 - r_h dray_2) / r2^2.
    d_rays = (
        turn(-cphi * x + sphi * y, -sphi * x - cphi * y, 0.0),
        (cpsi * (-sth * q0 + cth), spsi * (-sth * q0 + cth), -cth * q0 - sth),
        (-r1, r0, 0.0),
        turn(-sphi, cphi, 0.0),
        turn(-cphi, -sphi, 0.0),
    )
    k = -h / (r2 * r2)
    row_n = [k * (d[0] * r2 - r0 * d[2]) for d in d_rays]
    row_e = [k * (d[1] * r2 - r1 * d[2]) for d in d_rays]
    jacobian = np.array(
        [
            [row_n[0], row_n[1], row_n[2], -r0 / r2, row_n[3], row_n[4]],
            [row_e[0], row_e[1], row_e[2], -r1 / r2, row_e[3], row_e[4]],
        ]
    )
    return LineOfSight(
        north_m=camera_n - float(lever_n[0]),
        east_m=camera_e - float(lever_n[1]),
        down_m=-h - float(lever_n[2]),
        ground_range_m=math.hypot(camera_n, camera_e),
        azimuth_to_landmark_rad=math.atan2(r1, r0),
        jacobian_ne=jacobian,
    )

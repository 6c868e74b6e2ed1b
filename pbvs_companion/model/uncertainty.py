"""Linearised propagation of the inputs' 1-sigma to the north/east covariance of a fix.

``J diag(sigma^2) J^T`` with the analytic Jacobian of the line-of-sight solve (docs/model.md).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.model.camera import Intrinsics


def ne_covariance(
    jacobian_ne: NDArray[np.float64],
    *,
    sigma_roll_rad: float = 0.0,
    sigma_tilt_rad: float = 0.0,
    sigma_azimuth_rad: float = 0.0,
    sigma_height_m: float = 0.0,
    sigma_pixel_px: float = 0.0,
    intrinsics: Intrinsics | None = None,
    height_per_tilt_m_rad: float = 0.0,
) -> NDArray[np.float64]:
    """``J diag(sigma^2) J^T`` for the (2, 6) Jacobian of model.los; returns shape (2, 2).

    ``height_per_tilt_m_rad``: the height's error moves with the tilt's by this much (a height
    from landmark ranges along rays the attitude points), on top of its own ``sigma_height_m``.
    """
    if sigma_pixel_px and intrinsics is None:
        raise ValueError("a pixel sigma needs the intrinsics to become an angle")
    sx = sigma_pixel_px / intrinsics.fx_px if intrinsics is not None else 0.0
    sy = sigma_pixel_px / intrinsics.fy_px if intrinsics is not None else 0.0
    variances = np.array(
        [sigma_roll_rad**2, sigma_tilt_rad**2, sigma_azimuth_rad**2, sigma_height_m**2, sx * sx, sy * sy]
    )
    J = np.array(jacobian_ne, dtype=np.float64)
    J[:, 1] += J[:, 3] * height_per_tilt_m_rad
    cov = (J * variances) @ J.T
    return 0.5 * (cov + cov.T)


def horizontal_accuracy_m(cov_ne_m2: NDArray[np.float64]) -> float:
    """sqrt(var_north + var_east): the 1-sigma radius the FC outputs report."""
    return math.sqrt(max(0.0, float(cov_ne_m2[0, 0] + cov_ne_m2[1, 1])))

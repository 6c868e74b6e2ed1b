"""The paper's static camera attitude from accelerometer and magnetometer (Eq. 8-10): mode ``paper``.

Valid only at rest; kept to reproduce and compare with the paper. How its sensor axes map onto
ours, and Eq. 9's correction: docs/model.md.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.errors import InputError
from pbvs_companion.model.rotation import camera_angles

# Our camera axes expressed in the paper's camera axes.
_OURS_TO_PAPER = np.diag([-1.0, -1.0, 1.0])


def _paper_cx(angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _paper_cy(angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _paper_cz(angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def paper_angles(gravity_paper: NDArray[np.float64], field_paper: NDArray[np.float64]) -> tuple[float, float, float]:
    """Eq. 9 in the paper's own axes: ``(theta, phi, psi)`` of ``Cy(phi) Cx(theta) Cz(psi)``."""
    ax, ay, az = gravity_paper
    mx, my, mz = field_paper
    phi = math.atan2(ax, az)  # Eq. 9, second row: the paper prints tan(a_x2/a_z2), a typo.
    theta = -math.atan2(ay, ax * math.sin(phi) + az * math.cos(phi))  # Eq. 9, first row
    psi = math.atan2(  # Eq. 9, third row
        mx * math.sin(phi) * math.sin(theta) + mz * math.cos(phi) * math.sin(theta) + my * math.cos(theta),
        mx * math.cos(phi) - mz * math.sin(phi),
    )
    return theta, phi, psi


def paper_attitude(accel_m_s2: NDArray[np.float64], mag_ut: NDArray[np.float64]) -> tuple[float, float, float]:
    """``(roll_rad, tilt_rad, magnetic_azimuth_rad)`` of a camera at rest, in our convention.

    ``accel_m_s2`` is the specific force and ``mag_ut`` the (calibrated) field, both in our camera
    frame, shape (3,). The azimuth is against *magnetic* north.
    """
    f = np.asarray(accel_m_s2, dtype=float)
    m = np.asarray(mag_ut, dtype=float)
    if not (np.linalg.norm(f) > 1e-6 and np.linalg.norm(m) > 1e-9):
        raise InputError("accelerometer and magnetometer readings must be non-zero")
    gravity_paper = _OURS_TO_PAPER @ (-f)
    field_paper = _OURS_TO_PAPER @ m
    theta, phi, psi = paper_angles(gravity_paper, field_paper)
    R_paper = _paper_cy(phi) @ _paper_cx(theta) @ _paper_cz(psi)  # world (NED) to paper camera
    R_nc = R_paper.T @ _OURS_TO_PAPER
    return camera_angles(R_nc)

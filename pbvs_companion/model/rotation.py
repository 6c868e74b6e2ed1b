"""Rotations between the NED, body, gimbal and camera frames: the one place they are defined.

The frames, the paper's camera angles (``R_nc = Rz(azimuth) @ Ry(tilt) @ R_NADIR @ Rz(roll)``),
the body's ZYX attitude and the gimbal joints are in docs/conventions.md; ``R_ab`` maps
coordinates in frame b to frame a.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Matrix3 = NDArray[np.float64]

# Camera axes in NED when looking at nadir with the image top toward north.
R_NADIR: Matrix3 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
# Camera axes in the body frame when the gimbal joints are all zero (looking forward).
R_FORWARD: Matrix3 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def rot_x(angle_rad: float) -> Matrix3:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> Matrix3:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> Matrix3:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def camera_to_ned(roll_rad: float, tilt_rad: float, azimuth_rad: float) -> Matrix3:
    """R_nc from the paper's camera angles (see the module docstring for order and signs)."""
    return rot_z(azimuth_rad) @ rot_y(tilt_rad) @ R_NADIR @ rot_z(roll_rad)


def camera_angles(R_nc: Matrix3) -> tuple[float, float, float]:
    """Inverse of :func:`camera_to_ned`: ``(roll_rad, tilt_rad, azimuth_rad)``.

    At nadir (tilt 0) azimuth and roll turn about the same axis; the split is then arbitrary and
    the whole turn is returned as azimuth with roll 0.
    """
    axis = R_nc[:, 2]
    horizontal = math.hypot(axis[0], axis[1])
    tilt = math.atan2(horizontal, axis[2])
    if horizontal < 1e-9:
        # Image top direction (-y camera) carries the whole turn.
        top = -R_nc[:, 1]
        return 0.0, tilt, math.atan2(top[1], top[0])
    azimuth = math.atan2(axis[1], axis[0])
    residual = (rot_z(azimuth) @ rot_y(tilt) @ R_NADIR).T @ R_nc
    roll = math.atan2(residual[1, 0], residual[0, 0])
    return roll, tilt, azimuth


def body_to_ned(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Matrix3:
    """R_nb, aerospace ZYX Euler angles."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


def camera_in_body(yaw_rad: float, pitch_rad: float, roll_rad: float) -> Matrix3:
    """R_bc from gimbal joint angles (see the module docstring)."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad) @ R_FORWARD


def skew(v: NDArray[np.float64]) -> Matrix3:
    """The cross-product matrix ``[v]x`` with ``skew(a) @ b == cross(a, b)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi

"""Unit quaternions ``(w, x, y, z)`` (Hamilton, active): the rotation matrix, products and slerp.

``q`` represents the same rotation as ``R_ab`` when ``v_a = q * v_b * q^-1``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Quaternion = NDArray[np.float64]


def normalize(q: Quaternion) -> Quaternion:
    """``q`` scaled to unit norm, sign chosen with ``w >= 0``."""
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q))
    if n == 0.0 or not math.isfinite(n):
        raise ValueError("quaternion has no direction")
    q = q / n
    return -q if q[0] < 0.0 else q


def multiply(p: Quaternion, q: Quaternion) -> Quaternion:
    """The Hamilton product ``p * q`` (apply ``q`` first)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def conjugate(q: Quaternion) -> Quaternion:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def to_matrix(q: Quaternion) -> NDArray[np.float64]:
    """The 3x3 rotation matrix of unit quaternion ``q``."""
    w, x, y, z = q
    return np.array(
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    )


def from_matrix(R: NDArray[np.float64]) -> Quaternion:
    """The unit quaternion (``w >= 0``) of rotation matrix ``R`` (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    return normalize(q)


def from_rotation_vector(rv: NDArray[np.float64]) -> Quaternion:
    """The quaternion turning by ``|rv|`` radians about ``rv``."""
    rv = np.asarray(rv, dtype=float)
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return normalize(np.array([1.0, 0.5 * rv[0], 0.5 * rv[1], 0.5 * rv[2]]))
    axis = rv / angle
    half = 0.5 * angle
    return np.concatenate(([math.cos(half)], math.sin(half) * axis))


def to_rotation_vector(q: Quaternion) -> NDArray[np.float64]:
    """Inverse of :func:`from_rotation_vector`, angle in [0, pi]."""
    q = normalize(q)
    v = q[1:]
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return 2.0 * v
    angle = 2.0 * math.atan2(s, q[0])
    return angle * v / s


def angle_between(p: Quaternion, q: Quaternion) -> float:
    """The rotation angle (rad, in [0, pi]) taking ``p`` to ``q``."""
    d = abs(float(np.dot(normalize(p), normalize(q))))
    return 2.0 * math.acos(min(1.0, d))


def slerp(p: Quaternion, q: Quaternion, fraction: float) -> Quaternion:
    """Spherical linear interpolation from ``p`` (fraction 0) to ``q`` (fraction 1), shortest path."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    if float(np.dot(p, q)) < 0.0:
        q = -q
    # The half-angle by atan2 keeps full precision for nearly equal quaternions (acos does not).
    theta = 2.0 * math.atan2(float(np.linalg.norm(q - p)), float(np.linalg.norm(q + p)))
    s = math.sin(theta)
    if s < 1e-12:
        return normalize(p + fraction * (q - p))
    return normalize((math.sin((1.0 - fraction) * theta) * p + math.sin(fraction * theta) * q) / s)

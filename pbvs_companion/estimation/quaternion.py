"""Unit quaternions ``(w, x, y, z)`` (Hamilton, active): the rotation matrix, products and slerp.

``q`` represents the same rotation as ``R_ab`` when ``v_a = q * v_b * q^-1``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.model.vec3 import Mat3T

Quaternion = NDArray[np.float64]


def normalize(q: Quaternion) -> Quaternion:
    """``q`` scaled to unit norm, sign chosen with ``w >= 0``."""
    # Python floats: the attitude filter calls this several times per 200-Hz sample, and numpy's
    # per-call cost on 4-vectors is most of the work.
    w, x, y, z = np.asarray(q, dtype=float).tolist()
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n == 0.0 or not math.isfinite(n):
        raise ValueError("quaternion has no direction")
    if w < 0.0:
        n = -n
    return np.array([w / n, x / n, y / n, z / n])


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


def to_matrix(q: Quaternion) -> NDArray[np.float64]:
    """The 3x3 rotation matrix of unit quaternion ``q``."""
    w, x, y, z = np.asarray(q, dtype=float).tolist()
    return np.array(
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    )


def from_matrix(R: NDArray[np.float64]) -> Quaternion:
    """The unit quaternion (``w >= 0``) of rotation matrix ``R`` (Shepperd's method)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R, dtype=float).tolist()
    trace = r00 + r11 + r22
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = np.array([0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s])
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = np.array([(r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s])
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = np.array([(r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = np.array([(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s])
    return normalize(q)


def from_rotation_vector(rv: NDArray[np.float64]) -> Quaternion:
    """The quaternion turning by ``|rv|`` radians about ``rv``."""
    x, y, z = np.asarray(rv, dtype=float).tolist()
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return normalize(np.array([1.0, 0.5 * x, 0.5 * y, 0.5 * z]))
    k = math.sin(0.5 * angle) / angle
    return np.array([math.cos(0.5 * angle), k * x, k * y, k * z])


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


# --- scalar forms for the per-IMU-sample path ------------------------------------------------------
# At 200 Hz every numpy call on a 4-vector or a 3x3 matrix costs more than its arithmetic: these take
# and give tuples of Python floats (a matrix as three row tuples). tests/unit/estimation pins them to
# the numpy forms above.

QuatT = tuple[float, float, float, float]


def normalized_tuple(w: float, x: float, y: float, z: float) -> QuatT:
    """:func:`normalize` of ``(w, x, y, z)`` as a tuple."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n == 0.0 or not math.isfinite(n):
        raise ValueError("quaternion has no direction")
    if w < 0.0:
        n = -n
    return (w / n, x / n, y / n, z / n)


def matrix_rows(q: QuatT) -> Mat3T:
    """:func:`to_matrix` of the tuple ``q`` as three row tuples."""
    w, x, y, z = q
    return (
        (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)),
        (2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)),
        (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)),
    )


def from_rows(R: Mat3T) -> QuatT:
    """:func:`from_matrix` of three row tuples, as a tuple."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    trace = r00 + r11 + r22
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        return normalized_tuple(0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    if r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        return normalized_tuple((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    if r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        return normalized_tuple((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
    return normalized_tuple((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)


def rotation_vector_tuple(x: float, y: float, z: float) -> QuatT:
    """:func:`from_rotation_vector` of ``(x, y, z)`` as a tuple."""
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return normalized_tuple(1.0, 0.5 * x, 0.5 * y, 0.5 * z)
    k = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), k * x, k * y, k * z)


def slerp_tuple(p: QuatT, q: QuatT, fraction: float) -> QuatT:
    """:func:`slerp` of two tuples, as a tuple."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    if pw * qw + px * qx + py * qy + pz * qz < 0.0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    dw, dx, dy, dz = qw - pw, qx - px, qy - py, qz - pz
    sw, sx, sy, sz = qw + pw, qx + px, qy + py, qz + pz
    theta = 2.0 * math.atan2(
        math.sqrt(dw * dw + dx * dx + dy * dy + dz * dz), math.sqrt(sw * sw + sx * sx + sy * sy + sz * sz)
    )
    s = math.sin(theta)
    if s < 1e-12:
        return normalized_tuple(pw + fraction * dw, px + fraction * dx, py + fraction * dy, pz + fraction * dz)
    a, b = math.sin((1.0 - fraction) * theta), math.sin(fraction * theta)
    return normalized_tuple((a * pw + b * qw) / s, (a * px + b * qx) / s, (a * py + b * qy) / s, (a * pz + b * qz) / s)

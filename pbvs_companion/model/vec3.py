"""3-vectors and 3x3 matrices as tuples of floats, for the per-sample and per-tick paths.

At 100-200 calls a second on the event loop, numpy's per-call cost on 3-vectors was most of the
work. tests/unit/estimation/test_estimation_attitude_scalar.py pins these to numpy's products.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Vec3T = tuple[float, float, float]
Mat3T = tuple[Vec3T, Vec3T, Vec3T]

IDENTITY: Mat3T = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def vec3(v: Sequence[float]) -> Vec3T:
    x, y, z = v
    return (float(x), float(y), float(z))


def rows(R: NDArray[np.float64] | Mat3T) -> Mat3T:
    """A 3x3 array (or rows already) as row tuples."""
    if isinstance(R, tuple):
        return R
    (a, b, c), (d, e, f), (g, h, i) = np.asarray(R, dtype=float).tolist()
    return ((a, b, c), (d, e, f), (g, h, i))


def mat_vec(R: Mat3T, v: Vec3T) -> Vec3T:
    """``R @ v``."""
    a, b, c = R
    x, y, z = v
    return (a[0] * x + a[1] * y + a[2] * z, b[0] * x + b[1] * y + b[2] * z, c[0] * x + c[1] * y + c[2] * z)


def mat_t_vec(R: Mat3T, v: Vec3T) -> Vec3T:
    """``R.T @ v``."""
    a, b, c = R
    x, y, z = v
    return (a[0] * x + b[0] * y + c[0] * z, a[1] * x + b[1] * y + c[1] * z, a[2] * x + b[2] * y + c[2] * z)


def mat_mat(A: Mat3T, B: Mat3T) -> Mat3T:
    """``A @ B``."""
    # Written out (no generator over A's rows: a third of the call's cost at 300-400 calls a second).
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    return (
        (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22),
        (a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22),
        (a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22),
    )

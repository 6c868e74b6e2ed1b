"""Hard- and soft-iron magnetometer calibration by an ellipsoid fit (``pbvs-companion mag-calibrate``).

The calibration is ``m_cal = S (m_raw - b)``: ``b`` is the hard-iron offset, ``S`` maps the fitted
ellipsoid onto a sphere of the local field strength (docs/field-guide.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.errors import InputError

# A fit from a few readings, or from readings in one plane, is not an ellipsoid: refuse it.
MIN_SAMPLES = 50
# Readings from a turn about one axis only fill a plane; the third axis's spread is then ~noise.
MIN_SPREAD_RATIO = 0.05


@dataclass(frozen=True, slots=True)
class MagCalibration:
    """``m_cal = soft_iron @ (m_raw - hard_iron_ut)``; quality figures over the fitted samples."""

    hard_iron_ut: tuple[float, float, float]
    soft_iron: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
    field_strength_ut: float
    residual_rms_percent: float
    coverage_fraction: float
    samples: int

    def apply(self, mag_raw_ut: NDArray[np.float64]) -> NDArray[np.float64]:
        """Calibrate readings of shape (3,) or (N, 3)."""
        m = np.asarray(mag_raw_ut, dtype=float) - np.asarray(self.hard_iron_ut)
        return m @ np.asarray(self.soft_iron).T


def _coverage(directions: NDArray[np.float64]) -> float:
    """Fraction of 26 evenly spread direction bins (cube faces, edges, corners) that hold a sample."""
    bins = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)])
    bins = bins / np.linalg.norm(bins, axis=1, keepdims=True)
    nearest = np.argmax(directions @ bins.T, axis=1)
    return len(np.unique(nearest)) / len(bins)


def fit_ellipsoid(mag_raw_ut: NDArray[np.float64], field_strength_ut: float | None = None) -> MagCalibration:
    """Fit hard and soft iron to raw readings of shape (N, 3).

    ``field_strength_ut`` scales the result to the true field (the WMM total intensity at the
    site); without it the fitted mean radius is kept.
    """
    m = np.asarray(mag_raw_ut, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3 or len(m) < MIN_SAMPLES:
        raise InputError(f"need at least {MIN_SAMPLES} readings of 3 axes for an ellipsoid fit")
    if not np.all(np.isfinite(m)):
        raise InputError("readings contain NaN or infinity")
    spread = np.linalg.svd(m - m.mean(axis=0), compute_uv=False)
    if spread[-1] < MIN_SPREAD_RATIO * spread[0]:
        raise InputError("readings do not span 3 dimensions: turn the sensor through more directions")
    x, y, z = m[:, 0], m[:, 1], m[:, 2]
    # Quadric a x^2 + b y^2 + c z^2 + 2f yz + 2g xz + 2h xy + 2p x + 2q y + 2r z = 1.
    design = np.column_stack([x * x, y * y, z * z, 2 * y * z, 2 * x * z, 2 * x * y, 2 * x, 2 * y, 2 * z])
    coeffs, *_ = np.linalg.lstsq(design, np.ones(len(m)), rcond=None)
    a, b, c, f, g, h, p, q, r = coeffs
    quad = np.array([[a, h, g], [h, b, f], [g, f, c]])
    linear = np.array([p, q, r])
    try:
        center = -np.linalg.solve(quad, linear)
    except np.linalg.LinAlgError:
        raise InputError("readings do not span 3 dimensions: turn the sensor through more directions") from None
    scale = 1.0 + center @ quad @ center
    shape = quad / scale
    eigvals, eigvecs = np.linalg.eigh(shape)
    if np.any(eigvals <= 0.0):
        raise InputError("readings do not lie on an ellipsoid: turn the sensor through more directions")
    sqrt_shape = eigvecs @ np.diag(np.sqrt(eigvals)) @ eigvecs.T
    unit = (m - center) @ sqrt_shape.T
    radius = float(np.mean(np.linalg.norm(unit, axis=1)))  # 1 by construction, up to noise
    strength = (
        field_strength_ut if field_strength_ut is not None else float(np.mean(np.linalg.norm(m - center, axis=1)))
    )
    soft = sqrt_shape * (strength / radius)
    calibrated = (m - center) @ soft.T
    norms = np.linalg.norm(calibrated, axis=1)
    residual = float(np.sqrt(np.mean((norms / strength - 1.0) ** 2)) * 100.0)
    coverage = _coverage(calibrated / norms[:, None])
    return MagCalibration(
        hard_iron_ut=tuple(float(v) for v in center),  # type: ignore[arg-type]
        soft_iron=tuple(tuple(float(v) for v in row) for row in soft),  # type: ignore[arg-type]
        field_strength_ut=strength,
        residual_rms_percent=residual,
        coverage_fraction=coverage,
        samples=len(m),
    )


def to_config_toml(cal: MagCalibration) -> str:
    """The calibration as the ``[estimation.attitude]`` keys of the config file."""
    rows = ", ".join("[" + ", ".join(f"{v:.6f}" for v in row) + "]" for row in cal.soft_iron)
    hard = ", ".join(f"{v:.4f}" for v in cal.hard_iron_ut)
    quality = "good" if cal.residual_rms_percent < 2.0 and cal.coverage_fraction > 0.7 else "poor"
    return (
        f"# Magnetometer calibration from {cal.samples} readings: residual {cal.residual_rms_percent:.2f} % RMS of "
        f"{cal.field_strength_ut:.2f} uT, {math.floor(cal.coverage_fraction * 100)} % of directions covered ({quality}).\n"
        "[estimation.attitude]\n"
        f"mag_hard_iron_ut = [{hard}]\n"
        f"mag_soft_iron = [{rows}]\n"
    )

"""The magnetometer's calibration: the configured hard/soft iron, and the in-flight hard-iron fit.

See docs/estimation.md (Attitude).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray


def calibrate_mag(
    mag_raw_ut: Sequence[float], hard_iron_ut: Sequence[float], soft_iron: Sequence[Sequence[float]]
) -> NDArray[np.float64]:
    """Hard/soft-iron corrected field ``W @ (m_raw - b)``, shape (3,)."""
    return np.asarray(soft_iron, dtype=float) @ (np.asarray(mag_raw_ut, dtype=float) - np.asarray(hard_iron_ut))


CovRows = tuple[tuple[float, ...], ...]


def azimuth_sigma_from_cov(cov: CovRows, east_mag_c: Sequence[float], horizontal_field_ut: float) -> float:
    """The azimuth 1-sigma (rad) a hard-iron covariance ``cov`` (uT^2) causes where magnetic east
    is ``east_mag_c`` (camera frame) and the horizontal field ``horizontal_field_ut``."""
    if horizontal_field_ut <= 0.0:
        return 0.0
    e0, e1, e2 = east_mag_c
    variance = (
        e0 * (cov[0][0] * e0 + cov[0][1] * e1 + cov[0][2] * e2)
        + e1 * (cov[1][0] * e0 + cov[1][1] * e1 + cov[1][2] * e2)
        + e2 * (cov[2][0] * e0 + cov[2][1] * e1 + cov[2][2] * e2)
    )
    return math.sqrt(max(0.0, variance)) / horizontal_field_ut


class InflightHardIron:
    """The magnetometer's residual hard iron, fitted in flight as the centre of the field's sphere.

    A hard-iron offset ``h`` fixed in the camera frame biases the azimuth by up to
    ``asin(|h| / B_horizontal)`` (1 % of the field is 0.7 deg at 40 deg inclination), differently on
    every aircraft and calibration, so no constant sigma covers it well. As the gimbal turns, the
    calibrated samples ``m`` lie on a sphere ``|m - h| = B``: the linear least-squares fit
    ``|m|^2 = 2 m.h + k`` (``k = B^2 - |h|^2``, the radius left free so that an error in the
    field's strength cannot bias ``h``) gives the centre. A turn about one axis leaves the centre
    along that axis unobserved; the gimbal turns about the vertical, and an offset along the
    vertical changes the field's inclination, not its heading.

    The fit is Bayesian: a prior of ``prior_fraction`` of the field per axis (what the
    calibration left; the simulator's 1 % in any direction is 0.58 % per axis) is added to the
    normal equations, and its covariance is the mean squared error about the truth. So the azimuth
    sigma it gives is this flight's, not a constant over flights: the prior's until the gimbal
    turns, falling as the turns pin the centre down. The estimate is used once ``min_samples`` are
    in and the samples' directions spread over two axes (``min_spread``, the second-largest
    eigenvalue's square root of their direction scatter; 0.03, which the stabilisation jitter
    reaches in a hover): directions that only the magnetometer's noise spreads carry no
    information, only a noise that grows with the samples. A centre beyond 4 sigma of the prior is
    not used: over a small turn a model the samples break (soft iron the calibration left, a
    disturbance) moves the centre far, as a residual this size does not.
    """

    def __init__(
        self,
        *,
        min_samples: int = 200,
        min_spread: float = 0.03,
        prior_fraction: float = 0.006,
        noise_fraction: float = 0.005,
    ) -> None:
        self.min_samples = int(min_samples)
        self.min_spread = float(min_spread)
        self.prior_fraction = float(prior_fraction)
        self.noise_fraction = float(noise_fraction)
        self.count = 0
        self._N = np.zeros((4, 4))
        self._r = np.zeros(4)
        self._sum_m = np.zeros(3)
        self._sum_u = np.zeros(3)
        self._sum_uu = np.zeros((3, 3))
        self._field_sq = 0.0
        # Samples not yet in the sums: added a hundred at a time, as one matrix product, before
        # each solve (the sums are read nowhere else), instead of two outer products per sample.
        self._pending: list[tuple[float, float, float]] = []
        self.offset_ut = np.zeros(3)
        self._offset_t = (0.0, 0.0, 0.0)
        # The fit's own covariance (uT^2): from the rows' noise, so it knows how well this flight's
        # turns have pinned the centre down, not how well flights do on average.
        self.offset_cov_ut2 = np.zeros((3, 3))
        self._offset_cov_t: CovRows | None = None
        self._offset_cov_known = False
        self.ready = False

    def add(self, mag_ut: Sequence[float]) -> None:
        """One calibrated sample (before this correction)."""
        x, y, z = mag_ut
        if not x * x + y * y + z * z > 0.0:
            return
        self._pending.append((float(x), float(y), float(z)))
        self.count += 1
        if self.count % 100 == 0:
            self._accumulate()
            self._solve()

    def _accumulate(self) -> None:
        """The pending samples into the normal equations and the direction scatter."""
        if not self._pending:
            return
        m = np.array(self._pending)
        self._pending.clear()
        norm_sq = np.einsum("ij,ij->i", m, m)
        a = np.column_stack([2.0 * m, np.ones(len(m))])
        self._N += a.T @ a
        self._r += a.T @ norm_sq
        self._sum_m += m.sum(axis=0)
        u = m / np.sqrt(norm_sq)[:, None]
        self._sum_u += u.sum(axis=0)
        self._sum_uu += u.T @ u
        self._field_sq += float(norm_sq.sum())

    def _solve(self) -> None:
        self._offset_cov_t = None  # the covariance may change below
        n = self.count
        field_sq = self._field_sq / n
        if not self.ready:
            # Before the fit: the offset is the prior's, zero within prior_fraction of the field.
            self.offset_cov_ut2 = np.eye(3) * (self.prior_fraction**2 * field_sq)
        if n < self.min_samples:
            return
        # Directions that only the noise spreads give the fit nothing but its own noise: the noise
        # terms taken out below would leave the prior alone to weigh a random, growing r.
        mean_u = self._sum_u / n
        spread = np.linalg.eigvalsh(self._sum_uu / n - np.outer(mean_u, mean_u))
        if math.sqrt(max(0.0, float(spread[1]))) < self.min_spread:
            return
        # The prior as information in the rows' units: a row's noise is about 2 B sigma_m
        # (sigma_m = noise_fraction B per axis), the prior's sigma prior_fraction B.
        prior = np.zeros((4, 4))
        prior[:3, :3] = np.eye(3) * (4.0 * self.noise_fraction**2 / self.prior_fraction**2) * field_sq
        # The sample's noise dm is in its row twice, in the regressor 2 m and in |m|^2 (as 2 m.dm):
        # E[2 dm (2 m.dm)] = 4 sigma^2 m and E[2 dm 2 dm^T] = 4 sigma^2 I. Left in, they bias the
        # centre along the samples' mean direction by sigma^2 over their scatter there (0.3 uT,
        # 0.7 % of the field, for a half turn at 60 deg of tilt); taken out, the fit is unbiased.
        noise_var = self.noise_fraction**2 * field_sq
        N = self._N + prior
        N[:3, :3] -= 4.0 * noise_var * n * np.eye(3)
        r = self._r.copy()
        r[:3] -= 4.0 * noise_var * self._sum_m
        try:
            information_inv = np.linalg.inv(N)
        except np.linalg.LinAlgError:
            return
        p = information_inv @ r
        offset = p[:3]
        if not np.all(np.isfinite(offset)) or float(offset @ offset) > 16.0 * self.prior_fraction**2 * field_sq:
            # Beyond 4 sigma of the prior: not this residual but a model the samples break (soft
            # iron left, a disturbance), which a small turn turns into a large centre.
            return
        # A row |m|^2 errs by about 2 m.dm: variance 4 B^2 (noise_fraction B)^2.
        row_variance = 4.0 * self.noise_fraction**2 * field_sq * field_sq
        # The mean squared error about the truth, not the solve's nominal inverse: the equations
        # without the noise terms weigh the rows' noise as (N + prior), hence the sandwich. It also
        # counts the prior's pull towards zero, which is the whole estimate where nothing is seen.
        offset_cov = row_variance * (information_inv @ (self._N + prior) @ information_inv)[:3, :3]
        # With the noise terms taken out the equations are no longer positive by construction; the
        # prior keeps them so for any real flight, and a fit that is not is not believed.
        if not float(np.linalg.eigvalsh(offset_cov)[0]) > 0.0:
            return
        self.offset_ut = offset
        self._offset_t = (float(offset[0]), float(offset[1]), float(offset[2]))
        self.offset_cov_ut2 = offset_cov
        self._offset_cov_t = None
        self.ready = True

    @property
    def sigma_known(self) -> bool:
        """The fit's covariance is known (the prior's once the field's strength is): from 100 samples."""
        return self.offset_cov_rows() is not None

    def offset_cov_rows(self) -> CovRows | None:
        """The fit's covariance (uT^2) as row tuples, or None while it is not known; the same
        object until the next solve (per IMU sample this is a read of the cached value)."""
        if self._offset_cov_t is None:
            cov = tuple(tuple(row) for row in self.offset_cov_ut2.tolist())
            self._offset_cov_t = cov
            self._offset_cov_known = any(any(row) for row in cov)
        return self._offset_cov_t if self._offset_cov_known else None

    def azimuth_sigma_rad(self, east_mag_c: NDArray[np.float64], horizontal_field_ut: float) -> float:
        """The azimuth 1-sigma the fit's uncertainty causes at this attitude: an offset error moves
        the heading by its component along magnetic east (``east_mag_c``, camera frame) over the
        horizontal field."""
        cov = self.offset_cov_rows()
        return 0.0 if cov is None else azimuth_sigma_from_cov(cov, east_mag_c, horizontal_field_ut)

    def correct(self, mag_ut: NDArray[np.float64]) -> NDArray[np.float64]:
        return mag_ut - self.offset_ut if self.ready else mag_ut

    def correct_tuple(self, mag_ut: tuple[float, float, float]) -> tuple[float, float, float]:
        """:meth:`correct` of a tuple of floats."""
        if not self.ready:
            return mag_ut
        o = self._offset_t
        return (mag_ut[0] - o[0], mag_ut[1] - o[1], mag_ut[2] - o[2])

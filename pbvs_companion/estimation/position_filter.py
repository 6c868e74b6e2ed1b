"""The position filter: constant velocity in a local north/east(/down) frame, with integrity.

Each fix is gated by the chi-square test on its NIS before a Joseph-form update, optionally with
the FC's EKF velocity; the reported covariance is a consider analysis that counts the fix's slow
(azimuth, height, tilt) errors. The model, the gates and the resets: docs/estimation.md, "Position filter".
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from pbvs_companion.config.estimation import FilterConfig
from pbvs_companion.estimation.chi2 import chi2_ppf
from pbvs_companion.messages import Fix, PositionEstimate
from pbvs_companion.model.geodesy import local_ne_m, offset_ne_to_geodetic

_NO_ALT_SIGMA_M = 10.0  # reported when the fixes carry no altitude uncertainty
_SLOW_ERRORS = 3  # Fix.slow_ne_m's columns: azimuth, height, tilt (a fix with fewer: the rest zero)


def _inflation(correlation_s: float, dt_s: float) -> float:
    """How many fixes ``dt_s`` apart share one fix's information over ``correlation_s`` (at least 1)."""
    return max(1.0, correlation_s / dt_s) if dt_s > 0.0 else 1.0


def _transition(n: int, dt_s: float, q: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The constant-velocity model's ``F`` and ``Q`` over ``dt_s`` for ``n`` axes (white
    acceleration noise of PSD ``q``), built from nested lists of floats: a few times a frame and
    in the servo's pointing, where a block-by-block numpy build was 5 ``np.eye`` and 8 slices."""
    c3, c2, c1 = q * dt_s**3 / 3.0, q * dt_s**2 / 2.0, q * dt_s
    dim = 2 * n
    F = [[0.0] * dim for _ in range(dim)]
    Q = [[0.0] * dim for _ in range(dim)]
    for i in range(n):
        F[i][i] = F[n + i][n + i] = 1.0
        F[i][n + i] = dt_s
        Q[i][i] = c3
        Q[i][n + i] = Q[n + i][i] = c2
        Q[n + i][n + i] = c1
    return np.array(F), np.array(Q)


def _kf_predict(kf: KalmanFilter, F: NDArray[np.float64], Q: NDArray[np.float64]) -> None:
    """filterpy's ``predict(F=F, Q=Q)``, the same products, without the prior's copies nobody reads."""
    kf.x = np.dot(F, kf.x)
    kf.P = kf._alpha_sq * np.dot(np.dot(F, kf.P), F.T) + Q


def _kf_update(kf: KalmanFilter, z: NDArray[np.float64], R: NDArray[np.float64], H: NDArray[np.float64]) -> None:
    """filterpy's Joseph-form ``update(z, R=R, H=H)`` of a column ``z``, the same products in the same
    order, without the ``deepcopy`` of ``z`` and the posterior's copies it makes (twice a fix)."""
    y = z - np.dot(H, kf.x)
    PHT = np.dot(kf.P, H.T)
    S = np.dot(H, PHT) + R
    SI = kf.inv(S)
    K = np.dot(PHT, SI)
    kf.x = kf.x + np.dot(K, y)
    I_KH = kf._I - np.dot(K, H)
    kf.P = np.dot(np.dot(I_KH, kf.P), I_KH.T) + np.dot(np.dot(K, R), K.T)
    kf.y, kf.S, kf.SI, kf.K = y, S, SI, K


class Outcome(enum.Enum):
    """What :meth:`PositionFilter.update` did with a fix."""

    INITIALISED = "initialised"
    ACCEPTED = "accepted"
    REJECTED = "rejected"
    RESET = "reset"
    OUT_OF_ORDER = "out_of_order"
    INVALID = "invalid"


@dataclass(slots=True)
class FilterCounters:
    accepted: int = 0
    rejected: int = 0
    resets: int = 0
    out_of_order: int = 0
    invalid: int = 0
    velocity_accepted: int = 0
    velocity_rejected: int = 0


class PositionFilter:
    """Constant-velocity Kalman filter over per-frame fixes (see the module docstring)."""

    def __init__(self, config: FilterConfig, ref_lat_deg: float, ref_lon_deg: float, ref_alt_m: float) -> None:
        self.config = config
        self.ref_lat_deg = ref_lat_deg
        self.ref_lon_deg = ref_lon_deg
        self.ref_alt_m = ref_alt_m
        self.axes = 3 if config.track_down else 2
        self.dim = 2 * self.axes
        self.kf = KalmanFilter(dim_x=self.dim, dim_z=self.axes)
        self.kf.H = np.hstack([np.eye(self.axes), np.zeros((self.axes, self.axes))])
        self.counters = FilterCounters()
        self.last_nis = math.nan
        self.gate_nis: dict[int, float] = {d: chi2_ppf(config.gate_probability, d) for d in (2, 3)}
        self.t_ns: int | None = None
        self._last_accept_t_ns: int | None = None
        self._last_velocity_t_ns: int | None = None
        self._consecutive_rejections = 0
        self._alt_m = ref_alt_m
        self._sigma_alt_m = _NO_ALT_SIGMA_M
        # The consider analysis: the filter error's covariance (reported), its cross-covariance
        # with the slow errors (in their sigmas) and theirs.
        self._P_err = np.zeros((self.dim, self.dim))
        self._P_err_slow = np.zeros((self.dim, _SLOW_ERRORS))
        self._P_slow = np.eye(_SLOW_ERRORS)

    @property
    def state(self) -> NDArray[np.float64]:
        """The state vector, shape (4,) or (6,): positions then velocities."""
        return self.kf.x.ravel().copy()

    @property
    def covariance(self) -> NDArray[np.float64]:
        return self.kf.P.copy()

    @property
    def error_covariance(self) -> NDArray[np.float64]:
        """The covariance the filter reports: its own, with the slow fix errors it cannot average."""
        return self._P_err.copy()

    def nees(self, true_state: NDArray[np.float64]) -> float:
        """Normalized estimation error squared (against the reported covariance) of a true state."""
        err = self.kf.x.ravel() - np.asarray(true_state, dtype=float)
        return float(err @ np.linalg.solve(self._P_err, err))

    def _transition(self, dt_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return _transition(self.axes, dt_s, self.config.accel_psd_m2_s3)

    def _slow(self, fix: Fix) -> NDArray[np.float64]:
        """The fix's displacement per sigma of its slow errors, shape (axes, 3); zero when off or unknown."""
        G = np.zeros((self.axes, _SLOW_ERRORS))
        if fix.slow_ne_m is not None and self.config.slow_error_correlation_s > 0.0:
            flat = np.asarray(fix.slow_ne_m, dtype=float)
            if flat.size not in (4, 2 * _SLOW_ERRORS):
                return G  # not a 2 x k of ours: not believed
            slow = flat.reshape(2, -1)
            R_ne = np.asarray(fix.cov_ne_m2, dtype=float).reshape(2, 2)
            # A slow part larger than the whole covariance is garbage: not believed.
            if np.all(np.isfinite(slow)) and np.linalg.eigvalsh(R_ne - slow @ slow.T)[0] >= -1e-9 * np.trace(R_ne):
                G[:2, : slow.shape[1]] = slow
        return G

    def _consider_predict(self, F: NDArray[np.float64], Q: NDArray[np.float64], dt_s: float) -> None:
        keep = (
            math.exp(-dt_s / self.config.slow_error_correlation_s) if self.config.slow_error_correlation_s > 0 else 0.0
        )
        self._P_err = F @ self._P_err @ F.T + Q
        self._P_err_slow = keep * (F @ self._P_err_slow)
        self._P_slow = keep * keep * self._P_slow + (1.0 - keep * keep) * np.eye(_SLOW_ERRORS)

    def _consider_update(
        self, K: NDArray[np.float64], H: NDArray[np.float64], R_fast: NDArray[np.float64], G: NDArray[np.float64]
    ) -> None:
        # error+ = (I - K H) error + K G slow + K noise, for the measurement z = H x + G slow + noise.
        A = np.eye(self.dim) - K @ H
        KG = K @ G
        cross = A @ self._P_err_slow @ KG.T
        P = A @ self._P_err @ A.T + cross + cross.T + KG @ self._P_slow @ KG.T + K @ R_fast @ K.T
        self._P_err = 0.5 * (P + P.T)
        self._P_err_slow = A @ self._P_err_slow + KG @ self._P_slow

    def _measurement(self, fix: Fix) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        north, east = local_ne_m(self.ref_lat_deg, self.ref_lon_deg, fix.lat_deg, fix.lon_deg)
        R_ne = np.asarray(fix.cov_ne_m2, dtype=float).reshape(2, 2)
        R_ne = 0.5 * (R_ne + R_ne.T)
        if not (np.all(np.isfinite(R_ne)) and np.linalg.eigvalsh(R_ne)[0] > 0.0 and math.isfinite(north + east)):
            return None
        if self.axes == 2:
            return np.array([north, east]), R_ne
        sigma_alt = fix.sigma_alt_m if math.isfinite(fix.sigma_alt_m) and fix.sigma_alt_m > 0.0 else _NO_ALT_SIGMA_M
        R = np.zeros((3, 3))
        R[:2, :2] = R_ne
        R[2, 2] = sigma_alt**2
        return np.array([north, east, self.ref_alt_m - fix.alt_m]), R

    def _initialise(self, fix: Fix, z: NDArray[np.float64], R: NDArray[np.float64]) -> None:
        n = self.axes
        self.kf.x = np.concatenate([z, np.zeros(n)]).reshape(-1, 1)
        P = np.zeros((self.dim, self.dim))
        P[:n, :n] = R
        P[n:, n:] = self.config.initial_velocity_sigma_m_s**2 * np.eye(n)
        self.kf.P = P
        # The first estimate is the fix: its error is the fix's, slow part included.
        G = self._slow(fix)
        self._P_err = P.copy()
        self._P_err_slow = np.zeros((self.dim, _SLOW_ERRORS))
        self._P_err_slow[:n] = G @ self._P_slow
        self.t_ns = fix.t_ns
        self._last_accept_t_ns = fix.t_ns
        self._last_velocity_t_ns = None
        self._consecutive_rejections = 0

    def reset(self) -> None:
        """Forget the state (e.g. on a landmark change); the next fix re-initialises and counts a reset."""
        if self.t_ns is not None:
            self.counters.resets += 1
        self.t_ns = None
        self._last_accept_t_ns = None

    def update(self, fix: Fix, velocity_m_s: NDArray[np.float64] | None = None) -> Outcome:
        """Absorb one fix (fixes must come in exposure-time order).

        ``velocity_m_s`` is an independent velocity at the fix's time, north/east(/down) like the
        state's, with ``config.velocity_sigma_m_s``; it is fused only if the fix is accepted.
        """
        meas = self._measurement(fix)
        if meas is None:
            self.counters.invalid += 1
            return Outcome.INVALID
        z, R = meas
        self._alt_m = fix.alt_m
        if math.isfinite(fix.sigma_alt_m) and fix.sigma_alt_m > 0.0:
            self._sigma_alt_m = fix.sigma_alt_m
        if self.t_ns is None:
            self._initialise(fix, z, R)
            self.counters.accepted += 1
            return Outcome.INITIALISED
        if fix.t_ns < self.t_ns:
            self.counters.out_of_order += 1
            return Outcome.OUT_OF_ORDER
        assert self._last_accept_t_ns is not None
        if (fix.t_ns - self._last_accept_t_ns) * 1e-9 > self.config.coast_limit_s:
            # Coasted out: the old state is no longer worth gating against.
            self.counters.resets += 1
            self._initialise(fix, z, R)
            self.counters.accepted += 1
            return Outcome.RESET
        step_s = (fix.t_ns - self.t_ns) * 1e-9
        F, Q = self._transition(step_s)
        _kf_predict(self.kf, F, Q)
        self._consider_predict(F, Q, step_s)
        self.t_ns = fix.t_ns
        H = self.kf.H
        y = z - (H @ self.kf.x).ravel()
        S = H @ self.kf.P @ H.T + R
        nis = float(y @ np.linalg.solve(S, y))
        self.last_nis = nis
        if nis > self.gate_nis[self.axes]:
            self.counters.rejected += 1
            self._consecutive_rejections += 1
            if self._consecutive_rejections >= self.config.reset_after_rejections:
                # The filter, not the fixes, is wrong (a jump, or a bad initialisation).
                self.counters.resets += 1
                self._initialise(fix, z, R)
                return Outcome.RESET
            return Outcome.REJECTED
        # Consecutive fixes share their attitude and height errors (they wander over a fraction of
        # a second): at 30 fixes/s, taking each as independent would make the filter ten times
        # too sure of itself. Spread one fix's information over the correlation time instead;
        # the gate above still judges each fix by its own covariance.
        dt_s = (fix.t_ns - self._last_accept_t_ns) * 1e-9
        _kf_update(self.kf, z.reshape(-1, 1), R * _inflation(self.config.error_correlation_s, dt_s), H)  # Joseph
        G = self._slow(fix)
        # The filter smooths over error_correlation_s; the fix's error without its slow part
        # decorrelates faster, and that is what the reported covariance counts. (A fix that does
        # not split its error is counted as the filter's gains count it.)
        reported_s = self.config.fast_error_correlation_s if G.any() else self.config.error_correlation_s
        self._consider_update(self.kf.K, H, (R - G @ G.T) * _inflation(reported_s, dt_s), G)
        if velocity_m_s is not None:
            self._update_velocity(fix.t_ns, np.asarray(velocity_m_s, dtype=float)[: self.axes])
        self.counters.accepted += 1
        self._consecutive_rejections = 0
        self._last_accept_t_ns = fix.t_ns
        return Outcome.ACCEPTED

    def _update_velocity(self, t_ns: int, velocity_m_s: NDArray[np.float64]) -> None:
        n = self.axes
        if velocity_m_s.shape != (n,) or not np.all(np.isfinite(velocity_m_s)):
            self.counters.velocity_rejected += 1
            return
        H = np.hstack([np.zeros((n, n)), np.eye(n)])
        R = self.config.velocity_sigma_m_s**2 * np.eye(n)
        y = velocity_m_s - (H @ self.kf.x).ravel()
        S = H @ self.kf.P @ H.T + R
        if float(y @ np.linalg.solve(S, y)) > self.gate_nis[n]:
            # A velocity that disagrees with the fixes is the source's fault (an EKF that has lost
            # its own aiding): the fixes alone carry the state.
            self.counters.velocity_rejected += 1
            return
        # An EKF's velocity error wanders slowly (its attitude and bias errors): as for the fixes,
        # at most one sample's information per correlation time.
        if self._last_velocity_t_ns is not None and t_ns > self._last_velocity_t_ns:
            dt_s = (t_ns - self._last_velocity_t_ns) * 1e-9
            R = R * _inflation(self.config.velocity_correlation_s, dt_s)
        elif self._last_velocity_t_ns is not None:
            return
        _kf_update(self.kf, velocity_m_s.reshape(-1, 1), R, H)
        self._consider_update(self.kf.K, H, R, np.zeros((n, _SLOW_ERRORS)))
        self._last_velocity_t_ns = t_ns
        self.counters.velocity_accepted += 1

    def predicted(self, t_ns: int) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """State and (reported) covariance propagated to ``t_ns`` (not stored), or None when uninitialised."""
        if self.t_ns is None:
            return None
        F, Q = self._transition(max(0.0, (t_ns - self.t_ns) * 1e-9))
        x = F @ self.kf.x
        P = F @ self._P_err @ F.T + Q
        return x.ravel(), P

    def estimate(self, t_ns: int, *, beyond_coast_limit: bool = False) -> PositionEstimate | None:
        """The estimate at ``t_ns``; None before the first fix or beyond the coasting limit.

        ``beyond_coast_limit`` gives the prediction past the limit too (``healthy`` False): never
        for the FC, but good enough to point the camera while its covariance is small.
        """
        if self.t_ns is None or self._last_accept_t_ns is None:
            return None
        age_s = (t_ns - self._last_accept_t_ns) * 1e-9
        if age_s > self.config.coast_limit_s and not beyond_coast_limit:
            return None
        pred = self.predicted(max(t_ns, self.t_ns))
        assert pred is not None
        x, P = pred
        n = self.axes
        lat, lon = offset_ne_to_geodetic(self.ref_lat_deg, self.ref_lon_deg, float(x[0]), float(x[1]))
        if n == 3:
            alt = self.ref_alt_m - float(x[2])
            sigma_down = math.sqrt(P[2, 2])
            vel = (float(x[3]), float(x[4]), float(x[5]))
        else:
            alt = self._alt_m
            sigma_down = self._sigma_alt_m
            vel = (float(x[2]), float(x[3]), 0.0)
        return PositionEstimate(
            t_ns=max(t_ns, self.t_ns),
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            vel_ned_m_s=vel,
            cov_ne_m2=(float(P[0, 0]), float(P[0, 1]), float(P[1, 0]), float(P[1, 1])),
            sigma_down_m=sigma_down,
            sigma_vel_m_s=math.sqrt(max(P[n, n], P[n + 1, n + 1])),
            reset_counter=self.counters.resets,
            healthy=age_s <= self.config.coast_limit_s,
        )

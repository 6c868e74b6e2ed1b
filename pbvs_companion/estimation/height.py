"""Height of the camera above the landmark: ISA barometer + GNSS/take-off reference + PnP range.

State ``[h, v_up, b, b_dot]``: height above the landmark plane (m), its rate (m/s), the baro
bias (pressure altitude minus true altitude: QNH offset and drift, m) and the drift rate (m/s).
Measurements (all filterpy ``KalmanFilter.update``, Joseph form):

* baro: ``z = pressure_altitude(p) - landmark_alt = h + b``;
* GNSS altitude while GNSS is good: ``z = alt - landmark_alt = h`` (this observes ``b``);
* take-off: ``z = takeoff_elevation - landmark_alt = h`` once, on the ground;
* PnP range along a ray with down-cosine ``c``: ``z = range = h / c`` (it bounds the drift in a
  long GNSS outage, where only ``h + b`` would be observed otherwise).
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from pbvs_companion.config.estimation import HeightConfig
from pbvs_companion.messages import BaroSample, GnssReport, HeightEstimate
from pbvs_companion.model.atmosphere import pressure_altitude_m


class HeightEstimator:
    """Kalman filter of the camera's height above the landmark (see the module docstring)."""

    def __init__(self, config: HeightConfig, landmark_alt_m: float) -> None:
        self.config = config
        self.landmark_alt_m = landmark_alt_m
        self.kf = KalmanFilter(dim_x=4, dim_z=1)
        self.t_ns: int | None = None
        self.referenced = False
        self.rejected_pnp = 0

    def _start(self, t_ns: int, baro_height_m: float) -> None:
        cfg = self.config
        self.kf.x = np.array([[baro_height_m], [0.0], [0.0], [0.0]])
        self.kf.P = np.diag([cfg.baro_bias_prior_m**2, 1.0, cfg.baro_bias_prior_m**2, (1.0 / 600.0) ** 2])
        # h and b start fully correlated: only their sum is known from the first pressure.
        self.kf.P[0, 2] = self.kf.P[2, 0] = -(cfg.baro_bias_prior_m**2) + cfg.baro_noise_m**2
        self.t_ns = t_ns

    def _predict(self, t_ns: int) -> None:
        assert self.t_ns is not None
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0.0:
            return
        cfg = self.config
        F = np.eye(4)
        F[0, 1] = dt
        F[2, 3] = dt
        qa, qd, qb = cfg.vertical_accel_psd_m2_s3, cfg.baro_drift_psd_m2_s3, cfg.baro_bias_psd_m2_s
        Q = np.zeros((4, 4))
        Q[:2, :2] = qa * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        Q[2:, 2:] = qd * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]]) + np.diag([qb * dt, 0.0])
        self.kf.predict(F=F, Q=Q)
        self.t_ns = t_ns

    def _update(self, z: float, H: np.ndarray, var: float) -> None:
        self.kf.update(np.array([[z]]), R=np.array([[var]]), H=H.reshape(1, 4))

    def update_baro(self, sample: BaroSample) -> None:
        """Absorb one barometer sample (ISA, standard sea-level reference: the bias absorbs QNH)."""
        baro_height = pressure_altitude_m(sample.pressure_pa) - self.landmark_alt_m
        if self.t_ns is None:
            self._start(sample.t_ns, baro_height)
            return
        self._predict(sample.t_ns)
        self._update(baro_height, np.array([1.0, 0.0, 1.0, 0.0]), self.config.baro_noise_m**2)

    def update_gnss(self, report: GnssReport) -> bool:
        """Reference to the FC's GNSS altitude if the fix is good; True when used."""
        cfg = self.config
        if cfg.reference != "gnss" or self.t_ns is None:
            return False
        if report.fix_type < cfg.gnss_min_fix_type or not math.isfinite(report.alt_m):
            return False
        sigma = max(cfg.gnss_vertical_sigma_m, 1.5 * report.h_acc_m if math.isfinite(report.h_acc_m) else 0.0)
        self._predict(report.t_ns)
        self._update(report.alt_m - self.landmark_alt_m, np.array([1.0, 0.0, 0.0, 0.0]), sigma**2)
        self.referenced = True
        return True

    def update_takeoff(self, t_ns: int, camera_above_ground_m: float = 0.0) -> bool:
        """On the ground at the configured take-off elevation: one reference measurement."""
        cfg = self.config
        if cfg.takeoff_elevation_m is None or self.t_ns is None:
            return False
        self._predict(t_ns)
        h = cfg.takeoff_elevation_m + camera_above_ground_m - self.landmark_alt_m
        self._update(h, np.array([1.0, 0.0, 0.0, 0.0]), cfg.takeoff_sigma_m**2)
        self.referenced = True
        return True

    def update_pnp_range(self, t_ns: int, range_m: float, sigma_range_m: float, ray_down_cosine: float) -> bool:
        """A solvePnP camera-landmark range along a ray whose unit vector has this down component."""
        if self.t_ns is None or not (range_m > 0.0 and sigma_range_m > 0.0 and ray_down_cosine > 0.05):
            return False
        self._predict(t_ns)
        H = np.array([1.0 / ray_down_cosine, 0.0, 0.0, 0.0])
        innovation = range_m - float(H @ self.kf.x.ravel())
        S = float(H @ self.kf.P @ H) + sigma_range_m**2
        if innovation**2 > self.config.pnp_gate_sigma**2 * S:
            self.rejected_pnp += 1
            return False
        self._update(range_m, H, sigma_range_m**2)
        self.referenced = True
        return True

    def estimate(self, t_ns: int) -> HeightEstimate | None:
        """Height at ``t_ns`` (propagated, not stored); None until referenced."""
        if self.t_ns is None or not self.referenced:
            return None
        dt = max(0.0, (t_ns - self.t_ns) * 1e-9)
        h = float(self.kf.x[0, 0] + self.kf.x[1, 0] * dt)
        var = float(self.kf.P[0, 0] + 2 * dt * self.kf.P[0, 1] + dt * dt * self.kf.P[1, 1])
        var += self.config.vertical_accel_psd_m2_s3 * dt**3 / 3.0
        return HeightEstimate(t_ns=max(t_ns, self.t_ns), height_above_landmark_m=h, sigma_m=math.sqrt(var))

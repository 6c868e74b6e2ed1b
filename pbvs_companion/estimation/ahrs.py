"""The ``ahrs`` camera attitude: imufusion's AHRS on the camera-frame sensors, with what a vibrating,
manoeuvring gimbal needs besides (rotation-compensated low-pass, gyro-bias integrator, span-aligned
accelerometer reference, in-flight hard iron, declination). See docs/estimation.md (Attitude).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import imufusion
import numpy as np
from numpy.typing import NDArray

from pbvs_companion.config.estimation import AttitudeConfig
from pbvs_companion.estimation import quaternion as quat
from pbvs_companion.estimation.attitude_history import AttitudeHistory, attitude_message
from pbvs_companion.estimation.hardiron import InflightHardIron, calibrate_mag
from pbvs_companion.estimation.specific_force import SpecificForceIntegral
from pbvs_companion.messages import CameraAttitude, ImuSample
from pbvs_companion.model.atmosphere import GRAVITY_M_S2
from pbvs_companion.model.rotation import rot_z

_MAX_DT_S = 0.1  # a longer gap in the IMU stream restarts the attitude (AhrsEstimator._reacquire)
# After a (re-)acquisition imufusion's start-up leaves the attitude within about a degree, which its
# steady gain then takes seconds to remove: the sigmas carry that much more, decaying with this
# time constant (measured: 0.2-0.3 m off at 10 m for 2-5 s after a 5-10 s gimbal freeze; at the
# first start the tilt was 0.5-0.76 deg off at 3-9 s against its 0.13 deg, simulator, gnss-dropout
# seed 4). At the first start the azimuth's own term (the magnetometer's innovation) covers it.
_REACQUIRED_SIGMA_RAD = math.radians(3.0)
_REACQUIRED_TAU_S = 5.0
# The specific-force integral reaches this far back: a velocity span (0.2 s at 10 Hz) that ended
# up to external_accel_timeout_s ago, and the FC's delay.
_SPAN_HISTORY_S = 1.5
_NO_FIELD = np.zeros(3)


@dataclass(slots=True)
class AhrsState:
    """Diagnostics of the ahrs estimator (for status/logs and the tests)."""

    initialised: bool
    gyro_bias_rad_s: tuple[float, float, float]
    accelerometer_ignored: bool
    magnetometer_ignored: bool
    acceleration_error_rad: float
    magnetic_error_rad: float
    dropped_samples: int


class AhrsEstimator:
    """Gyro + accelerometer + magnetometer attitude through imufusion (config mode ``ahrs``)."""

    def __init__(self, config: AttitudeConfig, declination_rad: float, nominal_rate_hz: float = 200.0) -> None:
        self.config = config
        # As arrays once: the config holds tuples, and this runs at 200 Hz.
        self._mag_hard_iron_ut = np.asarray(config.mag_hard_iron_ut, dtype=float)
        self._mag_soft_iron = np.asarray(config.mag_soft_iron, dtype=float)
        self.declination_rad = declination_rad
        self.history = AttitudeHistory(config.history_s)
        self._R_true_mag = rot_z(declination_rad)
        self._nominal_rate_hz = nominal_rate_hz
        self._ahrs = imufusion.Ahrs()
        settings = imufusion.AhrsSettings()
        settings.convention = imufusion.CONVENTION_NED
        settings.gain = config.acquire_gain if config.bias_acquire_s > 0.0 else config.gain
        settings.gyroscope_range = config.gyroscope_range_deg_s
        settings.acceleration_rejection = config.acceleration_rejection_deg
        settings.magnetic_rejection = config.magnetic_rejection_deg
        settings.rejection_timeout = config.recovery_trigger_period_s
        settings.sample_rate = nominal_rate_hz
        self._ahrs.set_settings(settings)
        self._settings = settings
        self._acquiring = config.bias_acquire_s > 0.0
        self._last_t_ns: int | None = None
        self._lp1: NDArray[np.float64] | None = None
        self._lp2: NDArray[np.float64] | None = None
        self._bias = np.zeros(3)
        self._since_accel_s = math.inf
        self._since_mag_s = math.inf
        self._dropped = 0
        self._aided_s = 0.0
        self._latest: CameraAttitude | None = None
        self.hard_iron = (
            InflightHardIron(
                min_spread=config.mag_inflight_min_spread,
                prior_fraction=config.mag_residual_hard_iron_fraction,
                noise_fraction=config.mag_noise_fraction,
            )
            if config.mag_inflight_hard_iron
            else None
        )
        self._prev_gyro: NDArray[np.float64] | None = None
        self._ext_accel_ned: NDArray[np.float64] | None = None
        self._ext_accel_t_ns: int | None = None
        self._ext_span: tuple[int, int, NDArray[np.float64]] | None = None
        self._specific_force = SpecificForceIntegral(_SPAN_HISTORY_S)
        self._aligned = False  # the last update's accelerometer reference was span-aligned
        self._R_nc: NDArray[np.float64] | None = None
        # The magnetometer's disagreement with the output, smoothed (rad): the AHRS's own azimuth
        # error while a gyro bias is still being learned (it lags the reference by bias / gain),
        # which no constant sigma knows of. (The accelerometer's is not used for the tilt: its
        # reference errs with every manoeuvre the FC's velocity does not resolve, and the
        # smoothed disagreement was 0.2-0.5 deg where the tilt's error was 0.07-0.2 deg.)
        self._azimuth_innovation_rad = 0.0
        self._east_mag_c = np.array([0.0, 1.0, 0.0])
        self._horizontal_field_ut = 0.0
        self.reacquisitions = 0  # IMU gaps after which the attitude was re-acquired from scratch
        self._reacquired_t_ns: int | None = None
        self._started_t_ns: int | None = None

    @property
    def latest(self) -> CameraAttitude | None:
        return self._latest

    def set_external_acceleration(self, t_ns: int, accel_ned_m_s2: Sequence[float]) -> None:
        """The vehicle's kinematic acceleration (NED, gravity excluded) at ``t_ns``, from the FC or a filter.

        It is held until a newer one arrives, for at most ``external_accel_timeout_s``; while it is
        fresh the accelerometer's reference is ``f - R_cn a`` (gravity alone) instead of ``f``.
        """
        a = np.asarray(accel_ned_m_s2, dtype=float)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            self._dropped += 1
            return
        if self._ext_accel_t_ns is not None and t_ns < self._ext_accel_t_ns:
            return
        self._ext_accel_ned = a
        self._ext_accel_t_ns = t_ns

    def set_external_acceleration_span(self, t0_ns: int, t1_ns: int, mean_accel_ned_m_s2: Sequence[float]) -> None:
        """The vehicle's mean kinematic acceleration (NED) over ``[t0, t1]``: a velocity difference.

        With ``external_accel_align`` the accelerometer's reference is then its own mean over
        the same span, rotated by the attitude at each sample, minus this: gravity as seen over
        that span, exact whatever the vehicle did in it. Compared with the estimate that made
        it, it corrects the estimate's error without the 0.1-0.25 s lag of an acceleration
        that is only known once the span is over ("Span-aligned reference" in docs/estimation.md).
        """
        a = np.asarray(mean_accel_ned_m_s2, dtype=float)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or t1_ns <= t0_ns:
            self._dropped += 1
            return
        if self._ext_span is not None and t1_ns <= self._ext_span[1]:
            return
        self._ext_span = (t0_ns, t1_ns, a)

    def _aligned_reference_c(self, t_ns: int) -> NDArray[np.float64] | None:
        """Gravity over the newest velocity span, in the camera frame of the previous estimate
        (which is what imufusion compares its accelerometer input with); None if unavailable."""
        span = self._ext_span
        if not self.config.external_accel_align or span is None or self._R_nc is None:
            return None
        t0_ns, t1_ns, a_mean = span
        if t_ns - t1_ns > self.config.external_accel_timeout_s * 1e9:
            return None
        f_mean_n = self._specific_force.mean(t0_ns, t1_ns)
        if f_mean_n is None:
            return None
        return self._R_nc.T @ (f_mean_n - a_mean)

    def _external_accel_c(self, t_ns: int) -> NDArray[np.float64] | None:
        if self._ext_accel_ned is None or self._ext_accel_t_ns is None or self._R_nc is None:
            return None
        if abs(t_ns - self._ext_accel_t_ns) > self.config.external_accel_timeout_s * 1e9:
            return None
        return self._R_nc.T @ self._ext_accel_ned

    @property
    def state(self) -> AhrsState:
        st = self._ahrs.get_internal_states()
        return AhrsState(
            initialised=not self._ahrs.get_flags().startup,
            gyro_bias_rad_s=(float(self._bias[0]), float(self._bias[1]), float(self._bias[2])),
            accelerometer_ignored=bool(st.accelerometer_ignored),
            magnetometer_ignored=bool(st.magnetometer_ignored),
            acceleration_error_rad=math.radians(float(st.acceleration_error)),
            magnetic_error_rad=math.radians(float(st.magnetic_error)),
            dropped_samples=self._dropped,
        )

    def _lowpass(self, accel: NDArray[np.float64], gyro: NDArray[np.float64], dt_s: float) -> NDArray[np.float64]:
        if self._lp1 is None or self._lp2 is None:
            self._lp1 = accel.copy()
            self._lp2 = accel.copy()
            return accel
        # A world-fixed vector seen from the camera turns by -omega*dt each step.
        dR_T = quat.to_matrix(quat.from_rotation_vector(-gyro * dt_s))
        alpha = 1.0 - math.exp(-2.0 * math.pi * self.config.accel_lowpass_hz * dt_s)
        self._lp1 = dR_T @ self._lp1
        self._lp2 = dR_T @ self._lp2
        self._lp1 += alpha * (accel - self._lp1)
        self._lp2 += alpha * (self._lp1 - self._lp2)
        return self._lp2

    def update(self, sample: ImuSample) -> CameraAttitude | None:
        """Absorb one IMU sample; return the attitude at ``sample.t_ns`` once initialised."""
        cfg = self.config
        if self._last_t_ns is None:
            self._started_t_ns = sample.t_ns
            dt_s = 1.0 / self._nominal_rate_hz
        else:
            dt_s = (sample.t_ns - self._last_t_ns) * 1e-9
            if dt_s <= 0.0:
                self._dropped += 1
                return None
            if dt_s > _MAX_DT_S:
                # The integral knows nothing of the gap: no span across it may be compared.
                self._specific_force.clear()
                self._reacquire(sample.t_ns)
            dt_s = min(dt_s, _MAX_DT_S)
        self._last_t_ns = sample.t_ns
        gyro_now = np.asarray(sample.gyro_rad_s, dtype=float)
        # Trapezoid: the mean of the two samples bounding the step integrates the step to second
        # order; the sample alone would put the attitude dt/2 ahead of the camera, which the
        # stabilisation jitter's ~2.5 rad/s turns into tenths of a degree.
        if cfg.gyro_trapezoid and self._prev_gyro is not None and dt_s < _MAX_DT_S:
            gyro = 0.5 * (gyro_now + self._prev_gyro) - self._bias
        else:
            gyro = gyro_now - self._bias
        self._prev_gyro = gyro_now
        specific_force = np.asarray(sample.accel_m_s2, dtype=float)
        ext = self._external_accel_c(sample.t_ns)
        accel = self._lowpass(specific_force if ext is None else specific_force - ext, gyro, dt_s)
        aligned = self._aligned_reference_c(sample.t_ns)
        self._aligned = aligned is not None
        if aligned is not None:
            accel = aligned
        if cfg.magnetometer:
            mag = calibrate_mag(sample.mag_ut, self._mag_hard_iron_ut, self._mag_soft_iron)
        else:
            mag = _NO_FIELD  # imufusion skips a zero field: gyro and accelerometer only
        # One sum: a NaN or an infinity in any of them carries through (this runs at 200 Hz).
        if not math.isfinite(float(gyro.sum() + accel.sum() + mag.sum())):
            self._dropped += 1
            return None
        if self.hard_iron is not None and cfg.magnetometer:
            self.hard_iron.add(mag)
            mag = self.hard_iron.correct(mag)
        self._ahrs.set_sample_period(dt_s)
        self._ahrs.update(np.degrees(gyro), accel / GRAVITY_M_S2, mag)
        R_mag = quat.to_matrix(quat.normalize(np.asarray(self._ahrs.get_quaternion(), dtype=float)))
        states = self._ahrs.get_internal_states()
        starting = bool(self._ahrs.get_flags().startup)
        flags = self._ahrs.get_flags()
        starting = bool(flags.startup)
        accel_used = not starting and not states.accelerometer_ignored
        mag_used = not starting and not states.magnetometer_ignored
        self._since_accel_s = 0.0 if accel_used else self._since_accel_s + dt_s
        self._since_mag_s = 0.0 if mag_used else self._since_mag_s + dt_s
        if starting:
            return None
        # The measured field in the output's frame: its heading is the magnetometer's innovation.
        horizontal = R_mag @ mag if mag_used else None
        if horizontal is not None:
            self._track_azimuth_innovation(R_mag, horizontal, dt_s)
        # A recovery forces a reference imufusion itself found wrong: never learn bias from it.
        self._update_bias(
            R_mag,
            accel,
            None if flags.magnetic_recovery else horizontal,
            accel_used and not flags.acceleration_recovery,
            dt_s,
        )
        self._aided_s += dt_s
        if self._acquiring and self._aided_s >= cfg.bias_acquire_s:
            # Acquisition over: the steady gain averages the airframe's accelerations longer.
            # set_settings keeps the quaternion (it only re-arms the recovery timers).
            self._acquiring = False
            self._settings.gain = cfg.gain
            self._ahrs.set_settings(self._settings)
        R_nc = self._R_true_mag @ R_mag
        self._R_nc = R_nc
        self._specific_force.push(sample.t_ns, R_nc @ specific_force, dt_s)
        sigmas = self._sigmas()
        self.history.push(sample.t_ns, R_nc, sigmas)
        self._latest = attitude_message(sample.t_ns, R_nc, sigmas)
        return self._latest

    def _reacquire(self, t_ns: int) -> None:
        """After a gap in the IMU stream the camera turned by an unknown amount: start over.

        Coasting on the old quaternion gave fixes metres off that claimed decimetres (a 5 s
        gimbal freeze: 1.2 m off, 0.06 m claimed). imufusion's restart re-runs its start-up
        (3 s of high gain on the accelerometer and magnetometer) and nothing is reported until
        it is over (reporting after 0.5 s of it gave fixes 1.9 m off); then the sigmas carry the
        rest of the convergence (``_REACQUIRED_SIGMA_RAD``, decaying). The history forgets
        everything before the gap, so that no frame's attitude is interpolated across it. The
        gyro bias learned so far is kept.
        """
        self._ahrs.restart()
        self._reacquired_t_ns = t_ns
        self.history.clear()
        self._latest = None
        self._R_nc = None
        self._lp1 = self._lp2 = None
        self._prev_gyro = None
        self._ext_span = None
        self.reacquisitions += 1

    def _update_bias(
        self,
        R_mag: NDArray[np.float64],
        accel: NDArray[np.float64],
        horizontal: NDArray[np.float64] | None,
        accel_used: bool,
        dt_s: float,
    ) -> None:
        """``horizontal``: the measured field in the output's frame, None where the magnetometer is not to be learned from."""
        ki = self.config.bias_gain_per_s2
        if self._aided_s < self.config.bias_acquire_s:
            ki *= self.config.bias_acquire_factor
        if ki == 0.0:
            return
        error_n = np.zeros(3)
        if accel_used:
            up_meas_n = R_mag @ (accel / np.linalg.norm(accel))
            # up x (0, 0, -1), written out: np.cross costs more than the rest of this update.
            error_n[0] -= up_meas_n[1]
            error_n[1] += up_meas_n[0]
        if horizontal is not None:
            norm = math.hypot(horizontal[0], horizontal[1])
            if norm > 0.0:
                error_n += np.array([0.0, 0.0, -horizontal[1] / norm])
        if not error_n.any():
            return
        # Mahony PI: the integral of the (camera-frame) error is the bias estimate.
        self._bias -= ki * (R_mag.T @ error_n) * dt_s
        limit = math.radians(self.config.max_gyro_bias_deg_s)
        np.clip(self._bias, -limit, limit, out=self._bias)

    def _track_azimuth_innovation(
        self, R_mag: NDArray[np.float64], horizontal: NDArray[np.float64], dt_s: float
    ) -> None:
        norm = math.hypot(horizontal[0], horizontal[1])
        if norm <= 0.0:
            return
        self._horizontal_field_ut = norm
        self._east_mag_c = R_mag.T @ np.array([0.0, 1.0, 0.0])
        tau_s = self.config.innovation_tau_s
        if tau_s > 0.0:
            heading = math.atan2(horizontal[1], horizontal[0])
            self._azimuth_innovation_rad += min(1.0, dt_s / tau_s) * (heading - self._azimuth_innovation_rad)

    def _sigmas(self) -> tuple[float, float, float]:
        cfg = self.config
        growth = math.radians(cfg.unaided_growth_deg_s)
        base_tilt_deg = cfg.sigma_tilt_aligned_deg if self._aligned else cfg.sigma_tilt_deg
        s_tilt = math.hypot(math.radians(base_tilt_deg), growth * min(self._since_accel_s, 3600.0))
        if self.hard_iron is not None and self.hard_iron.sigma_known:
            # The fit's uncertainty at this heading (the prior's before the gimbal turns) beside
            # what remains with the reference exact.
            fit = self.hard_iron.azimuth_sigma_rad(self._east_mag_c, self._horizontal_field_ut)
            base_az = math.hypot(math.radians(cfg.sigma_azimuth_fitted_deg), fit)
        else:
            base_az = math.radians(cfg.sigma_azimuth_deg)
        s_az = math.hypot(base_az, growth * min(self._since_mag_s, 3600.0), self._azimuth_innovation_rad)
        s_roll = math.hypot(math.radians(cfg.sigma_roll_deg), growth * min(self._since_accel_s, 3600.0))
        if self._last_t_ns is None:
            return s_tilt, s_az, s_roll
        if self._reacquired_t_ns is not None:
            since_s = (self._last_t_ns - self._reacquired_t_ns) * 1e-9
            settling = _REACQUIRED_SIGMA_RAD * math.exp(-since_s / _REACQUIRED_TAU_S)
            s_az = math.hypot(s_az, settling)
        elif self._started_t_ns is not None:
            since_s = (self._last_t_ns - self._started_t_ns) * 1e-9
            settling = _REACQUIRED_SIGMA_RAD * math.exp(-since_s / _REACQUIRED_TAU_S)
        else:
            return s_tilt, s_az, s_roll
        return math.hypot(s_tilt, settling), s_az, math.hypot(s_roll, settling)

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
from pbvs_companion.estimation.attitude_history import AttitudeHistory, DeferredSigmas, attitude_message
from pbvs_companion.estimation.hardiron import CovRows, InflightHardIron, azimuth_sigma_from_cov
from pbvs_companion.estimation.specific_force import SpecificForceIntegral
from pbvs_companion.messages import CameraAttitude, ImuSample
from pbvs_companion.model.atmosphere import GRAVITY_M_S2
from pbvs_companion.model.rotation import rot_z
from pbvs_companion.model.vec3 import Mat3T, Vec3T, mat_mat, mat_t_vec, mat_vec, rows, vec3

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
_NO_FIELD_T = (0.0, 0.0, 0.0)
# (aligned, since_accel_s, since_mag_s, azimuth_innovation_rad, hard-iron covariance, east_mag_c,
# horizontal_field_ut, settling_since_s, reacquired): AhrsEstimator._sigma_inputs.
_SigmaInputs = tuple[bool, float, float, float, CovRows | None, Vec3T, float, float | None, bool]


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
        # ... and as Python floats, which the per-sample arithmetic below works in.
        self._hard_iron_t = vec3(self._mag_hard_iron_ut)
        self._soft_iron_t = rows(self._mag_soft_iron)
        self.declination_rad = declination_rad
        self.history = AttitudeHistory(config.history_s)
        self._R_true_mag = rot_z(declination_rad)
        self._R_true_mag_t = rows(self._R_true_mag)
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
        self._lp1: Vec3T | None = None
        self._lp2: Vec3T | None = None
        self._bias: Vec3T = (0.0, 0.0, 0.0)
        self._since_accel_s = math.inf
        self._since_mag_s = math.inf
        self._dropped = 0
        self._aided_s = 0.0
        self._latest: CameraAttitude | None = None
        # The newest (t_ns, R_nc, sigmas): its CameraAttitude is built when asked for (per frame,
        # not per sample).
        self._latest_raw: tuple[int, Mat3T, DeferredSigmas] | None = None
        self._resolve_sigmas = self._sigmas_from
        self.hard_iron = (
            InflightHardIron(
                min_spread=config.mag_inflight_min_spread,
                prior_fraction=config.mag_residual_hard_iron_fraction,
                noise_fraction=config.mag_noise_fraction,
            )
            if config.mag_inflight_hard_iron
            else None
        )
        self._prev_gyro: Vec3T | None = None
        self._ext_accel_ned: Vec3T | None = None
        self._ext_accel_t_ns: int | None = None
        self._ext_span: tuple[int, int, NDArray[np.float64]] | None = None
        self._specific_force = SpecificForceIntegral(_SPAN_HISTORY_S)
        self._aligned = False  # the last update's accelerometer reference was span-aligned
        self._R_nc: Mat3T | None = None
        # The magnetometer's disagreement with the output, smoothed (rad): the AHRS's own azimuth
        # error while a gyro bias is still being learned (it lags the reference by bias / gain),
        # which no constant sigma knows of. (The accelerometer's is not used for the tilt: its
        # reference errs with every manoeuvre the FC's velocity does not resolve, and the
        # smoothed disagreement was 0.2-0.5 deg where the tilt's error was 0.07-0.2 deg.)
        self._azimuth_innovation_rad = 0.0
        self._east_mag_c: Vec3T = (0.0, 1.0, 0.0)
        self._horizontal_field_ut = 0.0
        self.reacquisitions = 0  # IMU gaps after which the attitude was re-acquired from scratch
        self._reacquired_t_ns: int | None = None
        self._started_t_ns: int | None = None

    @property
    def latest(self) -> CameraAttitude | None:
        if self._latest is None and self._latest_raw is not None:
            t_ns, R_nc, deferred = self._latest_raw
            self._latest = attitude_message(t_ns, np.array(R_nc), deferred.resolve(deferred.inputs))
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
        self._ext_accel_ned = vec3(a)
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

    def _aligned_reference_c(self, t_ns: int) -> Vec3T | None:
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
        return mat_t_vec(self._R_nc, (f_mean_n[0] - a_mean[0], f_mean_n[1] - a_mean[1], f_mean_n[2] - a_mean[2]))

    def _external_accel_c(self, t_ns: int) -> Vec3T | None:
        if self._ext_accel_ned is None or self._ext_accel_t_ns is None or self._R_nc is None:
            return None
        if abs(t_ns - self._ext_accel_t_ns) > self.config.external_accel_timeout_s * 1e9:
            return None
        return mat_t_vec(self._R_nc, self._ext_accel_ned)

    @property
    def state(self) -> AhrsState:
        st = self._ahrs.get_internal_states()
        return AhrsState(
            initialised=not self._ahrs.get_flags().startup,
            gyro_bias_rad_s=self._bias,
            accelerometer_ignored=bool(st.accelerometer_ignored),
            magnetometer_ignored=bool(st.magnetometer_ignored),
            acceleration_error_rad=math.radians(float(st.acceleration_error)),
            magnetic_error_rad=math.radians(float(st.magnetic_error)),
            dropped_samples=self._dropped,
        )

    def _lowpass(self, accel: Vec3T, gyro: Vec3T, dt_s: float) -> Vec3T:
        if self._lp1 is None or self._lp2 is None:
            self._lp1 = self._lp2 = accel
            return accel
        # A world-fixed vector seen from the camera turns by -omega*dt each step.
        dR_T = quat.matrix_rows(quat.rotation_vector_tuple(-gyro[0] * dt_s, -gyro[1] * dt_s, -gyro[2] * dt_s))
        alpha = 1.0 - math.exp(-2.0 * math.pi * self.config.accel_lowpass_hz * dt_s)
        l1 = mat_vec(dR_T, self._lp1)
        l2 = mat_vec(dR_T, self._lp2)
        l1 = (
            l1[0] + alpha * (accel[0] - l1[0]),
            l1[1] + alpha * (accel[1] - l1[1]),
            l1[2] + alpha * (accel[2] - l1[2]),
        )
        l2 = (l2[0] + alpha * (l1[0] - l2[0]), l2[1] + alpha * (l1[1] - l2[1]), l2[2] + alpha * (l1[2] - l2[2]))
        self._lp1, self._lp2 = l1, l2
        return l2

    def update(self, sample: ImuSample) -> CameraAttitude | None:
        """Absorb one IMU sample; return the attitude at ``sample.t_ns`` once initialised."""
        return self.latest if self.absorb(sample) else None

    def absorb(self, sample: ImuSample) -> bool:
        """:meth:`update` without building its CameraAttitude: whether the sample gave an attitude."""
        cfg = self.config
        t_ns = sample.t_ns
        if self._last_t_ns is None:
            self._started_t_ns = t_ns
            dt_s = 1.0 / self._nominal_rate_hz
        else:
            dt_s = (t_ns - self._last_t_ns) * 1e-9
            if dt_s <= 0.0:
                self._dropped += 1
                return False
            if dt_s > _MAX_DT_S:
                # The integral knows nothing of the gap: no span across it may be compared.
                self._specific_force.clear()
                self._reacquire(t_ns)
            dt_s = min(dt_s, _MAX_DT_S)
        self._last_t_ns = t_ns
        gyro_now = vec3(sample.gyro_rad_s)
        bx, by, bz = self._bias
        # Trapezoid: the mean of the two samples bounding the step integrates the step to second
        # order; the sample alone would put the attitude dt/2 ahead of the camera, which the
        # stabilisation jitter's ~2.5 rad/s turns into tenths of a degree.
        prev = self._prev_gyro
        if cfg.gyro_trapezoid and prev is not None and dt_s < _MAX_DT_S:
            gyro = (
                0.5 * (gyro_now[0] + prev[0]) - bx,
                0.5 * (gyro_now[1] + prev[1]) - by,
                0.5 * (gyro_now[2] + prev[2]) - bz,
            )
        else:
            gyro = (gyro_now[0] - bx, gyro_now[1] - by, gyro_now[2] - bz)
        self._prev_gyro = gyro_now
        specific_force = vec3(sample.accel_m_s2)
        ext = self._external_accel_c(t_ns)
        if ext is not None:
            f = specific_force
            accel = self._lowpass((f[0] - ext[0], f[1] - ext[1], f[2] - ext[2]), gyro, dt_s)
        else:
            accel = self._lowpass(specific_force, gyro, dt_s)
        aligned = self._aligned_reference_c(t_ns)
        self._aligned = aligned is not None
        if aligned is not None:
            accel = aligned
        if cfg.magnetometer:
            m = vec3(sample.mag_ut)
            h = self._hard_iron_t
            mag = mat_vec(self._soft_iron_t, (m[0] - h[0], m[1] - h[1], m[2] - h[2]))
        else:
            mag = _NO_FIELD_T  # imufusion skips a zero field: gyro and accelerometer only
        # One sum: a NaN or an infinity in any of them carries through (this runs at 200 Hz).
        if not math.isfinite(sum(gyro) + sum(accel) + sum(mag)):
            self._dropped += 1
            return False
        if self.hard_iron is not None and cfg.magnetometer:
            self.hard_iron.add(mag)
            mag = self.hard_iron.correct_tuple(mag)
        ahrs = self._ahrs
        ahrs.set_sample_period(dt_s)
        ahrs.update(
            (math.degrees(gyro[0]), math.degrees(gyro[1]), math.degrees(gyro[2])),
            (accel[0] / GRAVITY_M_S2, accel[1] / GRAVITY_M_S2, accel[2] / GRAVITY_M_S2),
            mag,
        )
        R_mag = quat.matrix_rows(quat.normalized_tuple(*ahrs.get_quaternion().tolist()))
        states = ahrs.get_internal_states()
        flags = ahrs.get_flags()
        starting = bool(flags.startup)
        accel_used = not starting and not states.accelerometer_ignored
        mag_used = not starting and not states.magnetometer_ignored
        self._since_accel_s = 0.0 if accel_used else self._since_accel_s + dt_s
        self._since_mag_s = 0.0 if mag_used else self._since_mag_s + dt_s
        if starting:
            return False
        # The measured field in the output's frame: its heading is the magnetometer's innovation.
        horizontal = mat_vec(R_mag, mag) if mag_used else None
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
            ahrs.set_settings(self._settings)
        R_nc = mat_mat(self._R_true_mag_t, R_mag)
        self._R_nc = R_nc
        self._specific_force.push(t_ns, mat_vec(R_nc, specific_force), dt_s)
        # The sigmas are made only for the samples a frame reads (the history's, the latest).
        sigmas = DeferredSigmas(self._resolve_sigmas, self._sigma_inputs())
        self.history.push_rows(t_ns, R_nc, sigmas)
        self._latest = None
        self._latest_raw = (t_ns, R_nc, sigmas)
        return True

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
        self._latest_raw = None
        self._R_nc = None
        self._lp1 = self._lp2 = None
        self._prev_gyro = None
        self._ext_span = None
        self.reacquisitions += 1

    def _update_bias(
        self,
        R_mag: Mat3T,
        accel: Vec3T,
        horizontal: Vec3T | None,
        accel_used: bool,
        dt_s: float,
    ) -> None:
        """``horizontal``: the measured field in the output's frame, None where the magnetometer is not to be learned from."""
        ki = self.config.bias_gain_per_s2
        if self._aided_s < self.config.bias_acquire_s:
            ki *= self.config.bias_acquire_factor
        if ki == 0.0:
            return
        e0 = e1 = e2 = 0.0
        if accel_used:
            norm = math.sqrt(accel[0] * accel[0] + accel[1] * accel[1] + accel[2] * accel[2])
            up_meas_n = mat_vec(R_mag, (accel[0] / norm, accel[1] / norm, accel[2] / norm))
            # up x (0, 0, -1), written out.
            e0 = -up_meas_n[1]
            e1 = up_meas_n[0]
        if horizontal is not None:
            norm = math.hypot(horizontal[0], horizontal[1])
            if norm > 0.0:
                e2 = -horizontal[1] / norm
        if e0 == 0.0 and e1 == 0.0 and e2 == 0.0:
            return
        # Mahony PI: the integral of the (camera-frame) error is the bias estimate.
        c0, c1, c2 = mat_t_vec(R_mag, (e0, e1, e2))
        limit = math.radians(self.config.max_gyro_bias_deg_s)
        b0, b1, b2 = self._bias
        self._bias = (
            min(max(b0 - ki * c0 * dt_s, -limit), limit),
            min(max(b1 - ki * c1 * dt_s, -limit), limit),
            min(max(b2 - ki * c2 * dt_s, -limit), limit),
        )

    def _track_azimuth_innovation(self, R_mag: Mat3T, horizontal: Vec3T, dt_s: float) -> None:
        norm = math.hypot(horizontal[0], horizontal[1])
        if norm <= 0.0:
            return
        self._horizontal_field_ut = norm
        self._east_mag_c = R_mag[1]  # R_mag.T @ (0, 1, 0)
        tau_s = self.config.innovation_tau_s
        if tau_s > 0.0:
            heading = math.atan2(horizontal[1], horizontal[0])
            self._azimuth_innovation_rad += min(1.0, dt_s / tau_s) * (heading - self._azimuth_innovation_rad)

    def _sigmas(self) -> tuple[float, float, float]:
        """The newest sample's sigmas (tilt, azimuth, roll) in rad."""
        return self._sigmas_from(self._sigma_inputs())

    def _sigma_inputs(self) -> _SigmaInputs:
        """What the newest sample's sigmas are made of, as they stand now: the history keeps these
        (a tuple per IMU sample) and :meth:`_sigmas_from` makes the sigmas of the few a frame reads."""
        fit_cov = None
        if self.hard_iron is not None:
            fit_cov = self.hard_iron.offset_cov_rows()
        if self._last_t_ns is None:
            settling_since_s = None
        elif self._reacquired_t_ns is not None:
            settling_since_s = (self._last_t_ns - self._reacquired_t_ns) * 1e-9
        elif self._started_t_ns is not None:
            settling_since_s = (self._last_t_ns - self._started_t_ns) * 1e-9
        else:
            settling_since_s = None
        return (
            self._aligned,
            self._since_accel_s,
            self._since_mag_s,
            self._azimuth_innovation_rad,
            fit_cov,
            self._east_mag_c,
            self._horizontal_field_ut,
            settling_since_s,
            self._reacquired_t_ns is not None,
        )

    def _sigmas_from(self, inputs: _SigmaInputs) -> tuple[float, float, float]:
        cfg = self.config
        aligned, since_accel_s, since_mag_s, innovation_rad, fit_cov, east_mag_c, horizontal_ut, since_s, reacq = inputs
        growth = math.radians(cfg.unaided_growth_deg_s)
        base_tilt_deg = cfg.sigma_tilt_aligned_deg if aligned else cfg.sigma_tilt_deg
        s_tilt = math.hypot(math.radians(base_tilt_deg), growth * min(since_accel_s, 3600.0))
        if fit_cov is not None:
            # The fit's uncertainty at this heading (the prior's before the gimbal turns) beside
            # what remains with the reference exact.
            fit = azimuth_sigma_from_cov(fit_cov, east_mag_c, horizontal_ut)
            base_az = math.hypot(math.radians(cfg.sigma_azimuth_fitted_deg), fit)
        else:
            base_az = math.radians(cfg.sigma_azimuth_deg)
        s_az = math.hypot(base_az, growth * min(since_mag_s, 3600.0), innovation_rad)
        s_roll = math.hypot(math.radians(cfg.sigma_roll_deg), growth * min(since_accel_s, 3600.0))
        if since_s is None:
            return s_tilt, s_az, s_roll
        settling = _REACQUIRED_SIGMA_RAD * math.exp(-since_s / _REACQUIRED_TAU_S)
        if reacq:
            s_az = math.hypot(s_az, settling)
        return math.hypot(s_tilt, settling), s_az, math.hypot(s_roll, settling)

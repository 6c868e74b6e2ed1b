"""Camera attitude estimators (``paper``, ``ahrs``, ``joints_fc``) and the attitude history.

Every estimator produces ``R_nc`` (camera to true-north NED, see
:mod:`pbvs_companion.model.rotation`) and the paper's angles, and stores them in an
:class:`AttitudeHistory` so that a frame's fix can use the attitude at its exposure time.

The ``ahrs`` mode feeds imufusion's NED-convention AHRS with the camera-frame sensors directly:
imufusion's sensor frame may be any right-handed frame, and its NED output quaternion then *is*
``R_nc`` relative to magnetic north. The wrapper adds what imufusion lacks for a vibrating,
manoeuvring gimbal:

* a rotation-compensated low-pass on the accelerometer (vibration at 40-120 Hz is mostly linear
  acceleration; de-rotating the filter state with the gyro keeps the low-pass from lagging the
  camera's own turns);
* a gyro-bias integrator (Mahony PI) on the same gravity/heading errors imufusion uses, run only
  while imufusion accepts the accelerometer/magnetometer;
* hard/soft-iron calibration and the declination (true azimuth = magnetic + declination).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import imufusion
import numpy as np
from numpy.typing import NDArray

from pbvs_companion.config.estimation import AttitudeConfig
from pbvs_companion.estimation import quaternion as quat
from pbvs_companion.messages import CameraAttitude, ImuSample, JointAngles, VehicleAttitude
from pbvs_companion.model.atmosphere import GRAVITY_M_S2
from pbvs_companion.model.rotation import body_to_ned, camera_angles, camera_in_body, rot_z

_MAX_DT_S = 0.1  # a longer gap in the IMU stream restarts the attitude (AhrsEstimator._reacquire)
_NEAR_NADIR_RAD = math.radians(2.0)
# After a re-acquisition imufusion's start-up leaves the attitude within about a degree, which its
# steady gain then takes seconds to remove: the sigmas carry that much more, decaying with this
# time constant (measured: 0.2-0.3 m off at 10 m for 2-5 s after a 5-10 s gimbal freeze).
_REACQUIRED_SIGMA_RAD = math.radians(3.0)
_REACQUIRED_TAU_S = 5.0
# The specific-force integral reaches this far back: a velocity span (0.2 s at 10 Hz) that ended
# up to external_accel_timeout_s ago, and the FC's delay.
_SPAN_HISTORY_S = 1.5


def calibrate_mag(
    mag_raw_ut: Sequence[float], hard_iron_ut: Sequence[float], soft_iron: Sequence[Sequence[float]]
) -> NDArray[np.float64]:
    """Hard/soft-iron corrected field ``W @ (m_raw - b)``, shape (3,)."""
    return np.asarray(soft_iron, dtype=float) @ (np.asarray(mag_raw_ut, dtype=float) - np.asarray(hard_iron_ut))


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
        self.offset_ut = np.zeros(3)
        # The fit's own covariance (uT^2): from the rows' noise, so it knows how well this flight's
        # turns have pinned the centre down, not how well flights do on average.
        self.offset_cov_ut2 = np.zeros((3, 3))
        self.ready = False

    def add(self, mag_ut: NDArray[np.float64]) -> None:
        """One calibrated sample (before this correction)."""
        norm_sq = float(mag_ut @ mag_ut)
        if not norm_sq > 0.0:
            return
        a = np.array([2.0 * mag_ut[0], 2.0 * mag_ut[1], 2.0 * mag_ut[2], 1.0])
        self._N += np.outer(a, a)
        self._r += a * norm_sq
        self._sum_m += mag_ut
        u = mag_ut / math.sqrt(norm_sq)
        self._sum_u += u
        self._sum_uu += np.outer(u, u)
        self._field_sq += norm_sq
        self.count += 1
        if self.count % 100 == 0:
            self._solve()

    def _solve(self) -> None:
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
        self.offset_cov_ut2 = offset_cov
        self.ready = True

    @property
    def sigma_known(self) -> bool:
        """The fit's covariance is known (the prior's once the field's strength is): from 100 samples."""
        return bool(self.offset_cov_ut2.any())

    def azimuth_sigma_rad(self, east_mag_c: NDArray[np.float64], horizontal_field_ut: float) -> float:
        """The azimuth 1-sigma the fit's uncertainty causes at this attitude: an offset error moves
        the heading by its component along magnetic east (``east_mag_c``, camera frame) over the
        horizontal field."""
        if not self.sigma_known or horizontal_field_ut <= 0.0:
            return 0.0
        variance = float(east_mag_c @ self.offset_cov_ut2 @ east_mag_c)
        return math.sqrt(max(0.0, variance)) / horizontal_field_ut

    def correct(self, mag_ut: NDArray[np.float64]) -> NDArray[np.float64]:
        return mag_ut - self.offset_ut if self.ready else mag_ut


def attitude_message(t_ns: int, R_nc: NDArray[np.float64], sigmas_rad: Sequence[float]) -> CameraAttitude:
    """A CameraAttitude from ``R_nc`` and ``(sigma_tilt, sigma_azimuth, sigma_roll)``."""
    roll, tilt, azimuth = camera_angles(R_nc)
    return CameraAttitude(
        t_ns=t_ns,
        roll_rad=roll,
        tilt_rad=tilt,
        azimuth_rad=azimuth,
        sigma_tilt_rad=float(sigmas_rad[0]),
        sigma_azimuth_rad=float(sigmas_rad[1]),
        sigma_roll_rad=float(sigmas_rad[2]),
    )


class AttitudeHistory:
    """A time-ordered ring of ``(t_ns, q_nc, sigmas)`` covering at least ``span_s`` seconds.

    :meth:`rotation_at` interpolates by slerp between the two samples that bracket ``t_ns``; it
    never extrapolates beyond ``max_extrapolation_ns`` past the newest sample.
    """

    def __init__(self, span_s: float = 2.0, max_extrapolation_ns: int = 20_000_000) -> None:
        if span_s <= 0.0:
            raise ValueError("span_s must be positive")
        self.span_ns = int(span_s * 1e9)
        self.max_extrapolation_ns = max_extrapolation_ns
        self._t: list[int] = []
        self._q: list[NDArray[np.float64]] = []
        self._sigma: list[tuple[float, float, float]] = []
        self._start = 0  # entries before this index are expired

    def __len__(self) -> int:
        return len(self._t) - self._start

    def clear(self) -> None:
        self._t.clear()
        self._q.clear()
        self._sigma.clear()
        self._start = 0

    @property
    def newest_t_ns(self) -> int | None:
        return self._t[-1] if len(self) else None

    @property
    def oldest_t_ns(self) -> int | None:
        return self._t[self._start] if len(self) else None

    def push(self, t_ns: int, R_nc: NDArray[np.float64], sigmas_rad: Sequence[float]) -> None:
        """Append a sample; one not newer than the newest is ignored (out of order)."""
        if self._t and t_ns <= self._t[-1]:
            return
        self._t.append(t_ns)
        self._q.append(quat.from_matrix(R_nc))
        self._sigma.append((float(sigmas_rad[0]), float(sigmas_rad[1]), float(sigmas_rad[2])))
        horizon = t_ns - self.span_ns
        while self._start < len(self._t) - 1 and self._t[self._start + 1] <= horizon:
            self._start += 1
        if self._start > 1024 and self._start * 2 > len(self._t):
            del self._t[: self._start], self._q[: self._start], self._sigma[: self._start]
            self._start = 0

    def _bracket(self, t_ns: int) -> tuple[int, int, float] | None:
        if not len(self):
            return None
        t_list = self._t
        if t_ns < t_list[self._start]:
            return None
        if t_ns >= t_list[-1]:
            if t_ns - t_list[-1] > self.max_extrapolation_ns:
                return None
            return len(t_list) - 1, len(t_list) - 1, 0.0
        i = bisect.bisect_right(t_list, t_ns, lo=self._start) - 1
        t0, t1 = t_list[i], t_list[i + 1]
        return i, i + 1, (t_ns - t0) / (t1 - t0)

    def quaternion_at(self, t_ns: int) -> NDArray[np.float64] | None:
        """The slerped ``q_nc`` at ``t_ns``, or None when ``t_ns`` is outside the history."""
        b = self._bracket(t_ns)
        if b is None:
            return None
        i, j, f = b
        return self._q[i] if i == j else quat.slerp(self._q[i], self._q[j], f)

    def rotation_at(self, t_ns: int) -> NDArray[np.float64] | None:
        """``R_nc`` (3x3) at ``t_ns``, or None when ``t_ns`` is outside the history."""
        q = self.quaternion_at(t_ns)
        return None if q is None else quat.to_matrix(q)

    def attitude_at(self, t_ns: int) -> CameraAttitude | None:
        """The CameraAttitude at ``t_ns`` (sigmas: the larger of the two bracketing samples)."""
        b = self._bracket(t_ns)
        if b is None:
            return None
        i, j, f = b
        q = self._q[i] if i == j else quat.slerp(self._q[i], self._q[j], f)
        sigmas = tuple(max(a, c) for a, c in zip(self._sigma[i], self._sigma[j], strict=True))
        return attitude_message(t_ns, quat.to_matrix(q), sigmas)


class SpecificForceIntegral:
    """The running integral of the specific force rotated into NED, ``C(t) = sum R_nc f dt``.

    Its difference over ``[t0, t1]`` divided by the span is the mean specific force over exactly
    that span, which is what a velocity difference over the same span is compared with.
    """

    def __init__(self, span_s: float) -> None:
        self.span_ns = round(span_s * 1e9)
        self._t: deque[int] = deque()
        self._c: deque[NDArray[np.float64]] = deque()

    def clear(self) -> None:
        self._t.clear()
        self._c.clear()

    def push(self, t_ns: int, f_n_m_s2: NDArray[np.float64], dt_s: float) -> None:
        if self._t and t_ns <= self._t[-1]:
            return
        total = f_n_m_s2 * dt_s if not self._c else self._c[-1] + f_n_m_s2 * dt_s
        self._t.append(t_ns)
        self._c.append(total)
        while len(self._t) > 2 and t_ns - self._t[1] >= self.span_ns:
            self._t.popleft()
            self._c.popleft()

    def _at(self, t_ns: int) -> NDArray[np.float64] | None:
        t = self._t
        if not t or t_ns < t[0] or t_ns > t[-1]:
            return None
        i = bisect.bisect_left(t, t_ns)
        if t[i] == t_ns:
            return self._c[i]
        f = (t_ns - t[i - 1]) / (t[i] - t[i - 1])
        return self._c[i - 1] + f * (self._c[i] - self._c[i - 1])

    def mean(self, t0_ns: int, t1_ns: int) -> NDArray[np.float64] | None:
        """The mean over ``[t0, t1]``; None unless the integral covers all of it."""
        if t1_ns <= t0_ns:
            return None
        c0, c1 = self._at(t0_ns), self._at(t1_ns)
        if c0 is None or c1 is None:
            return None
        return (c1 - c0) / ((t1_ns - t0_ns) * 1e-9)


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
        mag = calibrate_mag(sample.mag_ut, self._mag_hard_iron_ut, self._mag_soft_iron)
        # One sum: a NaN or an infinity in any of them carries through (this runs at 200 Hz).
        if not math.isfinite(float(gyro.sum() + accel.sum() + mag.sum())):
            self._dropped += 1
            return None
        if self.hard_iron is not None:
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
        if self._reacquired_t_ns is not None and self._last_t_ns is not None:
            since_s = (self._last_t_ns - self._reacquired_t_ns) * 1e-9
            settling = _REACQUIRED_SIGMA_RAD * math.exp(-since_s / _REACQUIRED_TAU_S)
            s_tilt, s_az, s_roll = (
                math.hypot(s_tilt, settling),
                math.hypot(s_az, settling),
                math.hypot(s_roll, settling),
            )
        return s_tilt, s_az, s_roll


class PaperEstimator:
    """The paper's Eq. 8-10: accelerometer + magnetometer only, valid only at rest (mode ``paper``)."""

    def __init__(self, config: AttitudeConfig, declination_rad: float) -> None:
        self.config = config
        self.declination_rad = declination_rad
        self.history = AttitudeHistory(config.history_s)
        self._latest: CameraAttitude | None = None

    @property
    def latest(self) -> CameraAttitude | None:
        return self._latest

    def update(self, sample: ImuSample) -> CameraAttitude | None:
        """Attitude from this one sample (Eq. 8-10, magnetic azimuth + declination)."""
        from pbvs_companion.model.attitude_paper import paper_attitude

        cfg = self.config
        mag = calibrate_mag(sample.mag_ut, cfg.mag_hard_iron_ut, cfg.mag_soft_iron)
        roll, tilt, azimuth_mag = paper_attitude(np.asarray(sample.accel_m_s2, dtype=float), mag)
        from pbvs_companion.model.rotation import camera_to_ned

        R_nc = camera_to_ned(roll, tilt, azimuth_mag + self.declination_rad)
        sigmas = (
            math.radians(cfg.sigma_tilt_deg),
            math.radians(cfg.sigma_azimuth_deg),
            math.radians(cfg.sigma_roll_deg),
        )
        self.history.push(sample.t_ns, R_nc, sigmas)
        self._latest = attitude_message(sample.t_ns, R_nc, sigmas)
        return self._latest


def joints_fc_rotation(joints: JointAngles, vehicle: VehicleAttitude) -> NDArray[np.float64]:
    """``R_nc = R_nb(FC attitude) @ R_bc(gimbal joints)`` (3x3); the FC's yaw must be true heading."""
    return body_to_ned(vehicle.roll_rad, vehicle.pitch_rad, vehicle.yaw_rad) @ camera_in_body(
        joints.yaw_rad, joints.pitch_rad, joints.roll_rad
    )


def rotation_disagreement_rad(R_a: NDArray[np.float64], R_b: NDArray[np.float64]) -> float:
    """The angle (rad) of the rotation between two attitudes."""
    return quat.angle_between(quat.from_matrix(R_a), quat.from_matrix(R_b))


class JointsFcChecker:
    """Cross-checks ``ahrs`` against gimbal joints composed with the FC attitude (mode ``joints_fc``).

    In ``joints_fc`` mode the composed attitude is what the fix uses; the AHRS history is the
    check. A disagreement larger than the configured limit marks the attitude unhealthy.
    """

    def __init__(self, config: AttitudeConfig) -> None:
        self.config = config
        self.history = AttitudeHistory(config.history_s)
        self.disagreements = 0
        self.last_disagreement_rad = math.nan

    def update(
        self, joints: JointAngles, vehicle: VehicleAttitude, reference: AttitudeHistory | None = None
    ) -> tuple[CameraAttitude, bool]:
        """The composed attitude at the joints' time and whether it agrees with ``reference``."""
        cfg = self.config
        R_nc = joints_fc_rotation(joints, vehicle)
        sigmas = (
            math.radians(cfg.sigma_tilt_deg),
            math.radians(cfg.sigma_azimuth_deg),
            math.radians(cfg.sigma_roll_deg),
        )
        self.history.push(joints.t_ns, R_nc, sigmas)
        healthy = True
        if reference is not None:
            R_ref = reference.rotation_at(joints.t_ns)
            if R_ref is not None:
                self.last_disagreement_rad = rotation_disagreement_rad(R_nc, R_ref)
                if self.last_disagreement_rad > math.radians(cfg.joints_fc_max_disagreement_deg):
                    self.disagreements += 1
                    healthy = False
        return attitude_message(joints.t_ns, R_nc, sigmas), healthy


def make_attitude_estimator(config: AttitudeConfig, declination_rad: float) -> AhrsEstimator | PaperEstimator:
    """The IMU-driven estimator for ``config.mode`` (``joints_fc`` still runs the AHRS as its check)."""
    if config.mode == "paper":
        return PaperEstimator(config, declination_rad)
    return AhrsEstimator(config, declination_rad)

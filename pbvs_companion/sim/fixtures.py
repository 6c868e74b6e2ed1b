"""Deterministic sensor and trajectory fixtures for the estimator tests and tools/estimation_targets.py.

IMU and barometer samples from a camera trajectory, the AHRS scenario, the position filter's Monte
Carlo and the height outage run: docs/simulator.md, "Emulators".
"""

from __future__ import annotations

import datetime
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.config.estimation import HeightConfig
from pbvs_companion.messages import BaroSample, Fix, ImuSample
from pbvs_companion.model.atmosphere import altitude_pressure_pa
from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.sim.gimbal_sensors import SensorErrors, SensorModel
from pbvs_companion.sim.noise import band_noise, evaluate_together

AttitudeFn = Callable[[float], NDArray[np.float64]]
VectorFn = Callable[[float], NDArray[np.float64]]

# The paper's landmark (Fuzhou), WMM2025 main field there in early 2026, micro-tesla NED.
PAPER_FIELD_NED_UT = (35.78, -3.08, 29.89)


def rotation_log(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation vector of ``R`` (angle < pi)."""
    cos_angle = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    angle = math.acos(cos_angle)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-9:
        return 0.5 * w
    return angle / (2.0 * math.sin(angle)) * w


@dataclass(slots=True)
class ImuSimConfig:
    """Sensor model of the gimbal IMU (camera frame)."""

    rate_hz: float = 200.0
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_noise_rad_s: float = math.radians(0.1)  # per-sample standard deviation
    accel_noise_m_s2: float = 0.05
    vibration_rms_m_s2: float = 0.0  # per axis
    vibration_band_hz: tuple[float, float] = (40.0, 120.0)
    mag_field_ned_ut: tuple[float, float, float] = PAPER_FIELD_NED_UT
    mag_hard_iron_ut: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mag_soft_iron: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    mag_noise_ut: float = 0.3
    seed: int = 0


class ImuSimulator:
    """Turn a camera attitude trajectory and vehicle acceleration into ImuSamples.

    ``attitude(t_s)`` returns ``R_nc`` (3x3); ``accel_ned(t_s)`` the camera's kinematic
    acceleration in NED (m/s^2, gravity excluded). The raw magnetometer reading is
    ``m_raw = W^-1 (R_cn B_n) + b`` so that calibration ``W (m_raw - b)`` recovers the field.
    """

    def __init__(self, config: ImuSimConfig, attitude: AttitudeFn, accel_ned: VectorFn | None = None) -> None:
        self.config = config
        self._attitude = attitude
        self._accel_ned = accel_ned or (lambda _t: np.zeros(3))
        same_names = ("accel_noise_m_s2", "gyro_noise_rad_s", "gyro_bias_rad_s", "mag_noise_ut")
        errors = SensorErrors(
            **{name: getattr(config, name) for name in same_names},
            hard_iron_ut=config.mag_hard_iron_ut,
            soft_iron=config.mag_soft_iron,
        )
        # The field is given, not looked up, so the model's WMM date is never read.
        self._sensors = SensorModel(errors, datetime.date(2026, 1, 1), np.random.default_rng(config.seed))
        self._field_n = np.asarray(config.mag_field_ned_ut, dtype=float)
        vibration_rng = np.random.default_rng(config.seed + 1)
        self._vibration = band_noise(
            vibration_rng, config.vibration_rms_m_s2, config.vibration_band_hz, 3, 40, stratified=False
        )

    def true_rate_rad_s(self, t_s: float, h_s: float = 1e-4) -> NDArray[np.float64]:
        """Angular rate of the camera frame in the camera frame (central difference of R_nc)."""
        R0 = self._attitude(t_s - 0.5 * h_s)
        R1 = self._attitude(t_s + 0.5 * h_s)
        return rotation_log(R0.T @ R1) / h_s

    def sample(self, t_s: float) -> ImuSample:
        """The ImuSample at ``t_s`` (its t_ns is ``t_s`` in ns)."""
        R_nc = self._attitude(t_s)
        accel, gyro, mag = self._sensors.camera_imu(
            R_nc, self.true_rate_rad_s(t_s), self._accel_ned(t_s), self._field_n
        )
        accel = accel + self._vibration(t_s)
        return ImuSample(
            t_ns=round(t_s * 1e9),
            accel_m_s2=tuple(float(a) for a in accel),
            gyro_rad_s=tuple(float(g) for g in gyro),
            mag_ut=tuple(float(m) for m in mag),
            temperature_c=25.0,
        )

    def samples(self, t0_s: float, t1_s: float) -> list[ImuSample]:
        """Every sample from ``t0_s`` (inclusive) to ``t1_s`` (exclusive) at the IMU rate."""
        n = round((t1_s - t0_s) * self.config.rate_hz)
        return [self.sample(t0_s + i / self.config.rate_hz) for i in range(n)]


def manoeuvre_attitude(seed: int = 0, jitter_rad: float = math.radians(1.0)) -> AttitudeFn:
    """A tracking-like camera trajectory: tilt 55-80 deg, azimuth sweeping +-60 deg, roll +-3 deg.

    Slow components follow a fly-by; ``jitter_rad`` adds 2-6 Hz gimbal jitter (the paper saw 2-3 deg).
    """
    rng = np.random.default_rng(seed)
    phases = rng.uniform(0.0, 2.0 * math.pi, size=8)
    az0 = rng.uniform(-math.pi, math.pi)
    jf = rng.uniform(2.0, 6.0, size=3)

    def attitude(t_s: float) -> NDArray[np.float64]:
        tilt = math.radians(67.5) + math.radians(12.5) * math.sin(2 * math.pi * 0.03 * t_s + phases[0])
        azimuth = az0 + math.radians(60.0) * math.sin(2 * math.pi * 0.02 * t_s + phases[1])
        roll = math.radians(3.0) * math.sin(2 * math.pi * 0.11 * t_s + phases[2])
        tilt += jitter_rad * math.sin(2 * math.pi * jf[0] * t_s + phases[3])
        azimuth += jitter_rad * math.sin(2 * math.pi * jf[1] * t_s + phases[4])
        roll += 0.5 * jitter_rad * math.sin(2 * math.pi * jf[2] * t_s + phases[5])
        return camera_to_ned(roll, tilt, azimuth)

    return attitude


def horizontal_acceleration(peak_m_s2: float = 1.0, seed: int = 0, rest_s: float = 0.0) -> VectorFn:
    """Back-and-forth horizontal manoeuvring with ``peak_m_s2`` acceleration on each of N and E.

    Zero during the first ``rest_s`` seconds; the velocity stays bounded (a few m/s).
    """
    rng = np.random.default_rng(seed + 7)
    f_hz = rng.uniform(0.05, 0.25, size=2)
    ph = rng.uniform(0.0, 2.0 * math.pi, size=2)

    def accel(t_s: float) -> NDArray[np.float64]:
        if t_s < rest_s:
            return np.zeros(3)
        tt = t_s - rest_s
        ramp = min(1.0, tt / 2.0)
        return (
            ramp
            * peak_m_s2
            * np.array(
                [math.sin(2 * math.pi * f_hz[0] * tt + ph[0]), math.sin(2 * math.pi * f_hz[1] * tt + ph[1]), 0.0]
            )
        )

    return accel


def stop_and_go_acceleration(
    peak_m_s2: float = 1.0, seed: int = 0, rest_s: float = 0.0, end_s: float = 3600.0
) -> VectorFn:
    """Stop-and-go inspection flying: accelerate at ``peak_m_s2`` for 1-3 s in a random horizontal
    direction, cruise 2-6 s, brake at ``peak_m_s2`` for as long, hover 2-6 s, repeat.

    Pulses have 0.3 s raised-cosine edges; the velocity returns to zero after every leg.
    """
    rng = np.random.default_rng(seed + 11)
    pulses: list[tuple[float, float, NDArray[np.float64]]] = []
    t = rest_s + 1.0
    while t < end_s:
        heading = rng.uniform(0.0, 2.0 * math.pi)
        d = np.array([math.cos(heading), math.sin(heading), 0.0])
        dur = rng.uniform(1.0, 3.0)
        pulses.append((t, dur, d))
        t += dur + rng.uniform(2.0, 6.0)
        pulses.append((t, dur, -d))
        t += dur + rng.uniform(2.0, 6.0)
    starts = np.array([p[0] for p in pulses])
    edge_s = 0.3

    def accel(t_s: float) -> NDArray[np.float64]:
        i = int(np.searchsorted(starts, t_s, side="right")) - 1
        if i < 0:
            return np.zeros(3)
        t0, dur, d = pulses[i]
        tau = t_s - t0
        if tau > dur:
            return np.zeros(3)
        # Raised-cosine edges of edge_s on both sides; same area as a rectangle of length dur.
        if tau < edge_s:
            shape = 0.5 * (1.0 - math.cos(math.pi * tau / edge_s))
        elif tau > dur - edge_s:
            shape = 0.5 * (1.0 - math.cos(math.pi * (dur - tau) / edge_s))
        else:
            shape = 1.0
        return peak_m_s2 * shape * d

    return accel


@dataclass(slots=True)
class BaroSimConfig:
    """Barometer model: QNH offset, linear drift, white noise."""

    qnh_pa: float = 101_325.0
    drift_m_per_s: float = 0.5 / 600.0
    noise_m: float = 0.1
    seed: int = 0


class BaroSimulator:
    """Pressure for a true altitude: ISA at QNH, plus a drifting altitude error and noise."""

    def __init__(self, config: BaroSimConfig) -> None:
        self.config = config
        self._rng = np.random.default_rng(config.seed)

    def sample(self, t_s: float, altitude_msl_m: float) -> BaroSample:
        cfg = self.config
        apparent = altitude_msl_m + cfg.drift_m_per_s * t_s + self._rng.normal(0.0, cfg.noise_m)
        return BaroSample(
            t_ns=round(t_s * 1e9), pressure_pa=altitude_pressure_pa(apparent, cfg.qnh_pa), temperature_c=20.0
        )


@dataclass(slots=True)
class AttitudeErrors:
    """Error statistics of an attitude run (radians)."""

    tilt_rms_rad: float
    azimuth_rms_rad: float
    tilt_max_rad: float
    azimuth_max_rad: float
    samples: int


# The AHRS scenario's sensor errors: the worst case of "up to 0.5 deg/s" of gyro bias, and a
# hard- and soft-iron error the estimator must be configured to remove.
_SCENARIO_GYRO_BIAS_DEG_S = 0.5
_SCENARIO_HARD_IRON_UT = (12.0, -7.0, 4.0)
_SCENARIO_SOFT_IRON = ((1.05, 0.02, 0.0), (0.02, 0.97, -0.01), (0.0, -0.01, 1.01))
_SCENARIO_ACCEL_PEAK_M_S2 = 1.0


def attitude_scenario(
    *,
    seed: int = 0,
    rest_s: float = 10.0,
    manoeuvre_s: float = 120.0,
    vibration_rms_m_s2: float = 1.5,
    accel_profile: str = "stop_and_go",
) -> tuple[ImuSimulator, AttitudeFn, float]:
    """The AHRS scenario: rest, then a manoeuvre at 200 Hz; returns (sim, truth, t_end_s).

    ``accel_profile`` is ``"stop_and_go"`` (:func:`stop_and_go_acceleration`) or ``"sinusoid"``
    (:func:`horizontal_acceleration`, continuous: the accelerometer is never a gravity reference),
    both peaking at 1 m/s^2. The gyro bias is 0.5 deg/s on every axis with random signs;
    vibration is per axis.
    """
    rng = np.random.default_rng(seed + 100)
    signs = rng.choice([-1.0, 1.0], size=3)
    truth_motion = manoeuvre_attitude(seed)

    def truth(t_s: float) -> NDArray[np.float64]:
        return truth_motion(max(t_s, rest_s))

    cfg = ImuSimConfig(
        gyro_bias_rad_s=tuple(float(s) * math.radians(_SCENARIO_GYRO_BIAS_DEG_S) for s in signs),
        vibration_rms_m_s2=vibration_rms_m_s2,
        mag_hard_iron_ut=_SCENARIO_HARD_IRON_UT,
        mag_soft_iron=_SCENARIO_SOFT_IRON,
        seed=seed,
    )
    peak = _SCENARIO_ACCEL_PEAK_M_S2
    if accel_profile == "stop_and_go":
        accel = stop_and_go_acceleration(peak, seed, rest_s=rest_s, end_s=rest_s + manoeuvre_s)
    else:
        accel = horizontal_acceleration(peak, seed, rest_s=rest_s)
    sim = ImuSimulator(cfg, truth, accel)
    return sim, truth, rest_s + manoeuvre_s


def soft_iron_calibration(sim: ImuSimulator) -> tuple[tuple[float, float, float], tuple[tuple[float, ...], ...]]:
    """The exact (hard_iron_ut, soft_iron) calibration for a simulator's magnetometer model."""
    soft = np.asarray(sim.config.mag_soft_iron, dtype=float)
    return sim.config.mag_hard_iron_ut, tuple(tuple(float(v) for v in row) for row in soft)


def attitude_errors(estimates: list[tuple[float, NDArray[np.float64]]], truth: AttitudeFn) -> AttitudeErrors:
    """Tilt and azimuth error statistics of ``[(t_s, R_nc_estimate), ...]`` against ``truth``."""
    from pbvs_companion.model.rotation import camera_angles, wrap_pi

    tilt_err = []
    az_err = []
    for t_s, R in estimates:
        _, tilt_e, az_e = camera_angles(R)
        _, tilt_t, az_t = camera_angles(truth(t_s))
        tilt_err.append(tilt_e - tilt_t)
        az_err.append(wrap_pi(az_e - az_t))
    tilt = np.asarray(tilt_err)
    az = np.asarray(az_err)
    return AttitudeErrors(
        tilt_rms_rad=float(np.sqrt(np.mean(tilt**2))),
        azimuth_rms_rad=float(np.sqrt(np.mean(az**2))),
        tilt_max_rad=float(np.max(np.abs(tilt))),
        azimuth_max_rad=float(np.max(np.abs(az))),
        samples=len(tilt),
    )


@dataclass(slots=True)
class FilterMonteCarlo:
    """Results of :func:`position_filter_monte_carlo`."""

    mean_nees: NDArray[np.float64]  # (steps,) average NEES over runs
    nees_bounds: tuple[float, float]  # two-sided 95% bounds of the run-average NEES
    fraction_in_bounds: float
    mean_error_ne_m: NDArray[np.float64]  # (2,) error averaged over runs and steps
    mean_error_sigma_m: NDArray[np.float64]  # (2,) its standard error
    outliers: int
    outliers_rejected: int
    good_rejected: int
    good: int
    mean_nis: float
    resets: int


# The truth's white-acceleration PSD, which the filter is given (gentler than the flight default).
_MONTE_CARLO_ACCEL_PSD_M2_S3 = 0.5


def position_filter_monte_carlo(
    runs: int = 200,
    steps: int = 100,
    rate_hz: float = 10.0,
    *,
    outlier_rate: float = 0.05,
    seed: int = 0,
    error_correlation_s: float = 0.0,
    fix_error_tau_s: float = 0.0,
) -> FilterMonteCarlo:
    """NEES/NIS consistency of the position filter on truth drawn from its own CV model.

    Fix covariances are anisotropic like real fixes (range sigma 0.3-1.0 m, lateral 0.1-0.4 m,
    random bearing); outliers are displaced 5-30 m in a random direction, from the fourth fix on.
    ``fix_error_tau_s`` > 0 makes the fix errors first-order Gauss-Markov with that correlation
    time (as attitude and height errors are) instead of white; ``error_correlation_s`` is the
    filter's setting.
    """
    from pbvs_companion.config.estimation import FilterConfig
    from pbvs_companion.estimation.chi2 import chi2_ppf
    from pbvs_companion.estimation.position_filter import Outcome, PositionFilter

    rng = np.random.default_rng(seed)
    q = _MONTE_CARLO_ACCEL_PSD_M2_S3
    cfg = FilterConfig(accel_psd_m2_s3=q, error_correlation_s=error_correlation_s)
    dt = 1.0 / rate_hz
    L = np.linalg.cholesky(q * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]]))
    keep = math.exp(-dt / fix_error_tau_s) if fix_error_tau_s > 0.0 else 0.0
    nees = np.zeros((runs, steps))
    errors = np.zeros((runs, steps, 2))
    outliers = outliers_rejected = good_rejected = good = resets = 0
    nis_values = []
    for run in range(runs):
        filt = PositionFilter(cfg, _MC_REF_LAT_DEG, _MC_REF_LON_DEG, 10.0)
        pos = rng.uniform(-15.0, 15.0, 2)
        vel = rng.normal(0.0, 1.0, 2)
        fixes = _MonteCarloFixes(rng, keep)
        for k in range(steps):
            if k > 0:
                for axis in range(2):
                    w = L @ rng.normal(size=2)
                    pos[axis] += vel[axis] * dt + w[0]
                    vel[axis] += w[1]
            fix, is_outlier = fixes.next(pos, k, outlier_rate, round((run * 1000.0 + k * dt) * 1e9))
            outcome = filt.update(fix)
            if outcome is Outcome.RESET:
                resets += 1
            if is_outlier:
                outliers += 1
                outliers_rejected += outcome is Outcome.REJECTED
            elif k > 0:
                good += 1
                good_rejected += outcome is Outcome.REJECTED
                if outcome in (Outcome.ACCEPTED, Outcome.REJECTED):
                    nis_values.append(filt.last_nis)
            nees[run, k] = filt.nees(np.array([pos[0], pos[1], vel[0], vel[1]]))
            errors[run, k] = filt.state[:2] - pos
    mean_nees = nees.mean(axis=0)
    dof = 4 * runs
    bounds = (chi2_ppf(0.025, dof) / runs, chi2_ppf(0.975, dof) / runs)
    settled = mean_nees[10:]  # the first second starts from an uninformative velocity prior
    flat = errors[:, 10:, :].reshape(-1, 2)
    per_run = errors[:, 10:, :].mean(axis=1)
    return FilterMonteCarlo(
        mean_nees=mean_nees,
        nees_bounds=bounds,
        fraction_in_bounds=float(np.mean((settled >= bounds[0]) & (settled <= bounds[1]))),
        mean_error_ne_m=flat.mean(axis=0),
        mean_error_sigma_m=per_run.std(axis=0, ddof=1) / math.sqrt(runs),
        outliers=outliers,
        outliers_rejected=outliers_rejected,
        good_rejected=good_rejected,
        good=good,
        mean_nis=float(np.mean(nis_values)),
        resets=resets,
    )


_MC_REF_LAT_DEG, _MC_REF_LON_DEG = 26.054807, 119.198058


class _MonteCarloFixes:
    """One run's fixes: anisotropic covariances, white or Gauss-Markov errors, occasional outliers."""

    def __init__(self, rng: np.random.Generator, keep: float) -> None:
        self._rng = rng
        self._keep = keep  # the Gauss-Markov error's per-step correlation; 0 for white errors
        self._unit_error = rng.normal(size=2)
        self._run_cov: NDArray[np.float64] | None = None

    def next(self, pos: NDArray[np.float64], k: int, outlier_rate: float, t_ns: int) -> tuple[Fix, bool]:
        from pbvs_companion.model.geodesy import offset_ne_to_geodetic

        rng = self._rng
        bearing = rng.uniform(0.0, 2.0 * math.pi)
        rot = np.array([[math.cos(bearing), -math.sin(bearing)], [math.sin(bearing), math.cos(bearing)]])
        R = rot @ np.diag([rng.uniform(0.3, 1.0) ** 2, rng.uniform(0.1, 0.4) ** 2]) @ rot.T
        if self._keep > 0.0:
            # Correlated errors: one covariance per run, a Gauss-Markov unit error through it.
            if self._run_cov is None:
                self._run_cov = R
            R = self._run_cov
            keep = self._keep
            self._unit_error = keep * self._unit_error + math.sqrt(1.0 - keep * keep) * rng.normal(size=2)
        else:
            self._unit_error = rng.normal(size=2)
        z = pos + np.linalg.cholesky(R) @ self._unit_error
        is_outlier = k >= 3 and rng.random() < outlier_rate
        if is_outlier:
            direction = rng.uniform(0.0, 2.0 * math.pi)
            z = z + rng.uniform(5.0, 30.0) * np.array([math.cos(direction), math.sin(direction)])
        lat, lon = offset_ne_to_geodetic(_MC_REF_LAT_DEG, _MC_REF_LON_DEG, float(z[0]), float(z[1]))
        fix = Fix(t_ns, 0, lat, lon, 12.0, float(z[0]), float(z[1]), tuple(float(v) for v in R.ravel()), 0.2)
        return fix, is_outlier


# Normal gravity at the paper's landmark (26.05 N, Somigliana): the height filter adds the
# standard 9.80665, so its accelerometer-bias state has to absorb the difference.
LOCAL_GRAVITY_M_S2 = 9.7893


@dataclass(slots=True)
class HeightRun:
    """One run of :func:`height_outage_run`: the estimate against truth over the outage."""

    t_s: NDArray[np.float64]
    error_m: NDArray[np.float64]  # estimate minus truth
    sigma_m: NDArray[np.float64]  # the estimate's own 1-sigma

    @property
    def rms_m(self) -> float:
        return float(np.sqrt(np.mean(self.error_m**2)))

    @property
    def max_m(self) -> float:
        return float(np.max(np.abs(self.error_m)))

    @property
    def mean_nees(self) -> float:
        """Mean of (error / sigma)^2: 1 for an honest sigma."""
        return float(np.mean((self.error_m / self.sigma_m) ** 2))

    @property
    def within_2_sigma(self) -> float:
        """Share of the samples with |error| <= 2 sigma (0.954 for an honest Gaussian sigma)."""
        return float(np.mean(np.abs(self.error_m) <= 2.0 * self.sigma_m))


def _band(
    rng: np.random.Generator, t_s: NDArray[np.float64], rms: float, low_hz: float, high_hz: float, tones: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One channel of band-limited noise at the times ``t_s`` and its second derivative."""
    noise = band_noise(rng, rms, (low_hz, high_hz), 1, tones, stratified=False)
    value, accel = evaluate_together(t_s, [(noise, 0), (noise, 2)])
    return value[:, 0], accel[:, 0]


# The height outage's fixed sensor errors (docs/estimation.md, "Height").
_BARO_DRIFT_M_PER_600_S = 0.5
_PNP_SIGMA_FRACTION = 0.02
_IMU_RATE_HZ = 200.0
_ACCEL_BIAS_M_S2 = 0.1
_TILT_ERROR_RMS_RAD = math.radians(0.3)
_LANDMARK_ALT_M = 10.0
_GNSS_S = 60.0


def height_outage_run(
    *,
    outage_s: float = 600.0,
    pnp: bool = True,
    seed: int = 0,
    baro_noise_m: float = 0.15,
    baro_rate_hz: float = 50.0,
    drift: str = "linear",
    accel: bool = True,
    pnp_rate_hz: float = 10.0,
    pnp_scale_error: float = 0.0,
    config: HeightConfig | None = None,
) -> HeightRun:
    """GNSS good for 60 s, then an ``outage_s`` outage; baro drifting 0.5 m per 10 min.

    Truth: the camera climbs and descends 3-8 m above a landmark at 10 m MSL (90 s period),
    10-15 m away, with a gust response on top (5 cm RMS, 0.05-0.5 Hz, about 0.2 m/s^2 RMS).
    Sensors:

    * baro at ``baro_rate_hz``, white ``baro_noise_m``, QNH 500 Pa off standard; ``drift`` is
      ``"linear"`` (exactly 0.5 m per 600 s) or ``"random_walk"`` (0.5 m 1-sigma per 600 s, as
      the simulator's paper-field scenario);
    * GNSS altitude at 5 Hz (white, sigma 1.5 m) before the outage;
    * PnP range at ``pnp_rate_hz`` with 2 % of range (white), times ``1 + pnp_scale_error`` (a
      focal-length or marker-size error: unobservable, not in sigma);
    * if ``accel``, the down specific force at 200 Hz as the daemon would form it
      (:func:`_down_specific_force`).

    ``config`` defaults to ``HeightConfig(baro_noise_m=baro_noise_m)``.
    """
    from pbvs_companion.estimation.height import HeightEstimator
    from pbvs_companion.messages import GnssReport

    rng = np.random.default_rng(seed)
    est = HeightEstimator(config or HeightConfig(baro_noise_m=baro_noise_m), _LANDMARK_ALT_M)
    total = _GNSS_S + outage_s
    t_baro = np.arange(round(total * baro_rate_hz)) / baro_rate_hz
    h_true, _ = _height_truth(seed, t_baro)
    pressure_pa = _baro_pressures_pa(seed, t_baro, h_true, baro_noise_m, baro_rate_hz, drift)
    # Accelerometer events, merged with the baro ones in time order.
    events: list[tuple[float, int, float]] = []
    if accel:
        t_imu = np.arange(round(total * _IMU_RATE_HZ)) / _IMU_RATE_HZ
        f_down = _down_specific_force(seed, t_imu, total)
        events.extend((float(t), 0, float(f)) for t, f in zip(t_imu, f_down, strict=True))
    events.extend((float(t), 1, float(k)) for k, t in enumerate(t_baro))
    events.sort(key=lambda e: (e[0], e[1]))

    pnp_every = max(1, round(baro_rate_hz / pnp_rate_hz))
    gnss_every = max(1, round(baro_rate_hz / 5.0))
    times: list[float] = []
    errors: list[float] = []
    sigmas: list[float] = []
    for t, kind, value in events:
        t_ns = round(t * 1e9)
        if kind == 0:
            est.update_vertical_accel(t_ns, value)
            continue
        k = int(value)
        est.update_baro(BaroSample(t_ns, float(pressure_pa[k]), 20.0))
        h = float(h_true[k])
        if t < _GNSS_S and k % gnss_every == 0:
            alt = _LANDMARK_ALT_M + h + rng.normal(0.0, 1.5)
            est.update_gnss(GnssReport(t_ns, 3, 0.9, 1.0, 12, 26.0, 119.0, alt))
        if pnp and k % pnp_every == 0 and t > 1.0:
            ground = 12.5 + 2.5 * math.sin(2 * math.pi * t / 140.0)
            rng_m = math.hypot(h, ground)
            noisy_m = rng_m * (1.0 + pnp_scale_error) * (1.0 + rng.normal(0.0, _PNP_SIGMA_FRACTION))
            est.update_pnp_range(t_ns, noisy_m, _PNP_SIGMA_FRACTION * rng_m, h / rng_m)
        if t >= _GNSS_S:
            out = est.estimate(t_ns)
            assert out is not None
            times.append(t)
            errors.append(out.height_above_landmark_m - h)
            sigmas.append(out.sigma_m)
    return HeightRun(np.asarray(times), np.asarray(errors), np.asarray(sigmas))


def _height_truth(seed: int, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The camera's true height above the landmark and its vertical acceleration at the times ``t``."""
    w = 2.0 * math.pi / 90.0
    wob, wob_acc = _band(np.random.default_rng(seed + 1000), t, 0.05, 0.05, 0.5, 8)
    return 5.5 + 2.5 * np.sin(w * t) + wob, -2.5 * w * w * np.sin(w * t) + wob_acc


def _baro_pressures_pa(
    seed: int, t_baro: NDArray[np.float64], h_true: NDArray[np.float64], noise_m: float, rate_hz: float, drift: str
) -> NDArray[np.float64]:
    """The barometer's readings: the true altitude plus drift and white noise, at a QNH 500 Pa off standard."""
    baro_rng = np.random.default_rng(seed + 2000)
    n_baro = t_baro.size
    if drift == "linear":
        drift_at = _BARO_DRIFT_M_PER_600_S / 600.0 * t_baro
    else:
        step_sigma_m = _BARO_DRIFT_M_PER_600_S * math.sqrt(1.0 / (rate_hz * 600.0))
        drift_at = np.cumsum(baro_rng.normal(0.0, step_sigma_m, n_baro))
    apparent = _LANDMARK_ALT_M + h_true + drift_at + baro_rng.normal(0.0, noise_m, n_baro)
    return np.array([altitude_pressure_pa(float(a), 101_825.0) for a in apparent])


def _down_specific_force(seed: int, t_imu: NDArray[np.float64], total_s: float) -> NDArray[np.float64]:
    """The down specific force the daemon forms from the gimbal IMU and the AHRS, at the times ``t_imu``.

    Local gravity (not the standard value), white noise 0.05 m/s^2 and 1.5 m/s^2 RMS 40-120 Hz
    vibration per axis, a camera-frame bias of 0.1 m/s^2 per axis (random signs) plus a 0.02 m/s^2
    / 10 min random walk, projected through the turning gimbal (:func:`manoeuvre_attitude`), and
    the AHRS tilt error (0.3 deg RMS per axis, 0.01-0.2 Hz) acting on 1 m/s^2 stop-and-go
    horizontal accelerations.
    """
    n_imu = t_imu.size
    _, a_up = _height_truth(seed, t_imu)
    imu_rng = np.random.default_rng(seed + 3000)
    # The camera's down axis in the camera frame as the gimbal turns (20 Hz, interpolated).
    t_att = np.arange(0.0, total_s + 0.1, 0.05)
    attitude = manoeuvre_attitude(seed)
    down_c = np.array([attitude(float(t))[2, :] for t in t_att])
    down_c = np.stack([np.interp(t_imu, t_att, down_c[:, i]) for i in range(3)], axis=1)
    bias_c = _ACCEL_BIAS_M_S2 * imu_rng.choice([-1.0, 1.0], 3)
    walk_step_m_s2 = 0.02 * math.sqrt(1.0 / (_IMU_RATE_HZ * 600.0))
    bias_walk = np.cumsum(imu_rng.normal(0.0, walk_step_m_s2, (n_imu, 3)), axis=0)
    bias_down = ((bias_c + bias_walk) * down_c).sum(axis=1)
    vib, _ = _band(imu_rng, t_imu, 1.5, 40.0, 120.0, 40)
    tilt_n, _ = _band(imu_rng, t_imu, _TILT_ERROR_RMS_RAD, 0.01, 0.2, 12)
    tilt_e, _ = _band(imu_rng, t_imu, _TILT_ERROR_RMS_RAD, 0.01, 0.2, 12)
    horiz = stop_and_go_acceleration(1.0, seed, rest_s=0.0, end_s=total_s)
    t_h = np.arange(0.0, total_s + 0.1, 0.02)
    a_h = np.array([horiz(float(t))[:2] for t in t_h])
    a_n = np.interp(t_imu, t_h, a_h[:, 0])
    a_e = np.interp(t_imu, t_h, a_h[:, 1])
    # (I + [d]x) f for a small attitude error d: first order in the horizontal acceleration,
    # second order in gravity.
    leak = tilt_n * a_e - tilt_e * a_n + LOCAL_GRAVITY_M_S2 * (tilt_n**2 + tilt_e**2) / 2.0
    return -a_up - LOCAL_GRAVITY_M_S2 + imu_rng.normal(0.0, 0.05, n_imu) + vib + bias_down + leak

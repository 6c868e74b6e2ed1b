"""GNSS integrity: a one-sided CUSUM of the PBVS-GNSS disagreement, normalised by both covariances (pure).

Each GNSS sample is paired with the PBVS estimate at the same time. Their horizontal difference
``d`` (2-vector, m) is normalised by the sum of both covariances,

    z_k^2 = d^T (P_pbvs + sigma_g^2 I + (|v| tau)^2 I)^-1 d,        sigma_g = max(h_acc, floor),

which is chi-square with 2 degrees of freedom when both are honest (``tau``: the GNSS report's
latency, whose position lag ``|v| tau`` is the one error neither covariance holds). Page's CUSUM
accumulates the excess over a reference value ``k``, weighted by the time between samples so the
test does not depend on the GNSS rate, each sample's term clipped at ``z_max^2`` so that no single
outlier can reach the decision level:

    S_k = min(S_max, max(0, S_{k-1} + (min(z_k^2, z_max^2) - k) * dt_k)),      dt_k <= dt_max.

``S >= h_watch`` is the watch level (stop learning from GNSS), ``S >= h`` the alarm (take over).
The last time ``S`` was 0 is the CUSUM's estimate of when the drift began (the change point). The
thresholds and their false-alarm arithmetic: docs/integrity.md.

Velocity is tested with its own :class:`CusumConfig`, but not against the PBVS filter's velocity:
the filter fuses the FC's EKF velocity, and while the FC navigates on a spoofed GNSS that velocity
carries the spoofer's drift. The reference is the least-squares slope of PBVS's own positions over
``window_s`` (a biased velocity input shifts the filter's positions by a constant, not their
slope), against the GNSS's Doppler velocity over the same window, read off its own line at the
positions' mean time (:class:`VelocityWindow`). Per axis

    z_v^2 = |dv|^2 / (mean sigma_g^2 / n_g + 12 s^2 / (n_eff T^2) + sigma_v^2 + (|a| tau)^2),

``s^2`` the positions' residual variance about their line, ``n_eff = min(n, T / tau_f)`` their
independent count over their span ``T`` (the filter's positions hold one fix's information per
``tau_f``; its covariance is no measure here, being mostly errors that wander over seconds and
move a one-second slope little), ``sigma_v`` the honest disagreement of the two kinds of velocity, and
``|a| tau`` what the GNSS latency's uncertainty makes of an acceleration ``a`` (from the GNSS
velocities: a spoofer's steady drift does not change it).

The drift rate of the difference is a third CUSUM. An honest receiver's error wanders slowly
(correlated over a minute or more); a spoofer that walks the fix away moves it steadily, and its
rate shows long before its size does. Over the last ``rate_window_s`` the least-squares slope
``b`` of ``d(t)`` per axis is tested against its own scatter and an allowance for the honest
wander,

    z_r^2 = |b|^2 / (s^2 / sum (t_i - t_mean)^2 + sigma_rate^2 + (lag spread / T)^2),

``s^2`` the residual variance of the fit per axis (the white part of both errors, estimated from
the data, not assumed), ``sigma_rate`` the honest wander's rate, and the last term the change of
the GNSS latency's position lag ``|v| latency`` over the window (a speed change moves ``d``).
"""

from __future__ import annotations

import collections
import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


class IntegrityLevel(enum.Enum):
    OK = "ok"
    WATCH = "watch"  # GNSS suspect: nothing learns from it
    ALARM = "alarm"  # GNSS disagrees with PBVS: PBVS takes over


@dataclass(frozen=True, slots=True)
class CusumConfig:
    """Reference value ``k`` and decision levels ``h_watch``/``h`` (units: z^2 * s), per-sample clip."""

    k: float = 5.0
    h_watch: float = 0.4
    h: float = 1.0
    z2_max: float = 10.0  # each sample clipped here before the window mean: one outlier never alarms
    dt_max_s: float = 0.5  # a gap counts as this much at most
    s_max: float | None = None  # default h: the statistic decays from the alarm level in h / k s

    def __post_init__(self) -> None:
        if not 0.0 < self.h_watch < self.h:
            raise ValueError("need 0 < h_watch < h")
        if not (self.k > 0.0 and self.z2_max > self.k and self.dt_max_s > 0.0):
            raise ValueError("need k > 0, z2_max > k and dt_max_s > 0")

    @property
    def cap(self) -> float:
        return self.h if self.s_max is None else max(self.s_max, self.h)


POSITION_TEST = CusumConfig()
WINDOW_S = 1.0  # the position difference is averaged over this long: the GNSS's white noise out
WINDOW_MIN_SAMPLES = 3
# Velocity: a spoofer's drift is a velocity offset from its first second. k 6 is the 95 % point of
# chi-square 2 dof; h 1 needs a second of z^2 = 7 (a 0.5 m/s offset gives about 8-9).
VELOCITY_TEST = CusumConfig(k=6.0, h_watch=0.5, h=1.0, z2_max=20.0)
# Drift rate (chi-square 2 dof when honest): k 8 is the 98 % point, so an honest window that
# happens to fit a steep slope adds little and for a moment only.
RATE_TEST = CusumConfig(k=8.0, h_watch=1.0, h=2.0, z2_max=30.0)
RATE_WINDOW_S = 5.0
RATE_SIGMA_M_S = 0.1  # an honest receiver's error wanders at most about this fast (per axis, 1 sigma)
RATE_MIN_SAMPLES = 10


@dataclass(frozen=True, slots=True)
class RateTestConfig:
    """The drift-rate test: its CUSUM, window and the honest wander's rate allowance."""

    cusum: CusumConfig = RATE_TEST
    window_s: float = RATE_WINDOW_S
    sigma_rate_m_s: float = RATE_SIGMA_M_S
    enabled: bool = True
    # A slope counts only while the difference itself is this far out (z^2 of the position test):
    # a drift that matters has moved the fix; a steep fit to white noise around zero has not.
    position_z2_min: float = 1.0


@dataclass(frozen=True, slots=True)
class VelocityWindowConfig:
    """The velocity test's window and the honest allowances of its variance (module docstring)."""

    window_s: float = 1.0
    sigma_m_s: float = 0.1  # honest Doppler-vs-slope disagreement per axis (1 sigma)
    latency_s: float = 0.1  # the GNSS latency's uncertainty: |a| * this is a velocity error
    # PBVS's filtered positions hold one fix's information per this interval (the position filter's
    # estimation.filter.error_correlation_s): what the slope's independent count is.
    error_correlation_s: float = 0.25
    max_gap_s: float = 0.5  # a slope across a longer gap of either side would join two spells
    pbvs_gap_frames: float = 3.0  # PBVS positions further apart than this many of their usual interval: a gap
    min_gnss_samples: int = 3
    min_pbvs_samples: int = 4
    min_span_share: float = 0.6  # of window_s, spanned by each side's samples

    def __post_init__(self) -> None:
        if not (self.window_s > 0.0 and self.max_gap_s > 0.0 and 0.0 < self.min_span_share <= 1.0):
            raise ValueError("need window_s > 0, max_gap_s > 0 and 0 < min_span_share <= 1")
        if self.pbvs_gap_frames <= 1.0:
            raise ValueError("need pbvs_gap_frames > 1")
        if self.min_gnss_samples < 2 or self.min_pbvs_samples < 3:
            raise ValueError("need min_gnss_samples >= 2 and min_pbvs_samples >= 3")


class VelocityWindow:
    """The GNSS's Doppler velocity against the slope of PBVS's positions over the same window (pure).

    PBVS positions are N/E metres in any local frame that holds still over the window; the owner
    calls :meth:`clear_pbvs` when it changes frame or the filter jumps (a reset).
    """

    def __init__(self, config: VelocityWindowConfig = VelocityWindowConfig()) -> None:
        self.config = config
        self._gnss: collections.deque[tuple[float, ...]] = collections.deque()  # (t_s, north, east, sigma^2)
        self._pbvs: collections.deque[tuple[float, ...]] = collections.deque()  # (t_s, north, east)

    def clear_pbvs(self) -> None:
        self._pbvs.clear()

    def clear(self) -> None:
        self._gnss.clear()
        self._pbvs.clear()

    def _push(self, window: collections.deque[tuple[float, ...]], row: tuple[float, ...]) -> None:
        if window and row[0] <= window[-1][0]:
            return  # out of order or repeated: the newest sample stands
        if window and row[0] - window[-1][0] > self.config.max_gap_s:
            window.clear()
        window.append(row)
        while window and window[0][0] <= row[0] - self.config.window_s:
            window.popleft()

    def add_gnss(self, t_s: float, v_ne_m_s: tuple[float, float], sigma_m_s: float) -> None:
        if math.isfinite(t_s) and all(map(math.isfinite, v_ne_m_s)) and math.isfinite(sigma_m_s):
            self._push(self._gnss, (t_s, float(v_ne_m_s[0]), float(v_ne_m_s[1]), sigma_m_s**2))

    def add_pbvs(self, t_s: float, ne_m: tuple[float, float]) -> None:
        if math.isfinite(t_s) and all(map(math.isfinite, ne_m)):
            self._push(self._pbvs, (t_s, float(ne_m[0]), float(ne_m[1])))

    def difference(self, t_s: float) -> tuple[tuple[float, float], float]:
        """GNSS minus PBVS velocity (m/s N, E) over the window ending at ``t_s``, and its variance per axis.

        NaNs where either side has too few samples, too short a span, or nothing recent.
        """
        cfg = self.config
        unknown = ((math.nan, math.nan), math.nan)
        start = t_s - cfg.window_s
        gnss = [row for row in self._gnss if start < row[0] <= t_s]
        pbvs = [row for row in self._pbvs if start < row[0] <= t_s + 1e-9]
        if len(gnss) < cfg.min_gnss_samples or len(pbvs) < cfg.min_pbvs_samples:
            return unknown
        g = np.array(gnss)
        p = np.array(pbvs)
        # Across a few lost frames the filter coasts on its velocity (the FC's, a spoofer's too) and
        # its first fixes after them pull it back: the slope starts again after such a gap.
        step_s = np.diff(p[:, 0])
        if step_s.size:
            breaks = np.nonzero(step_s > cfg.pbvs_gap_frames * float(np.median(step_s)))[0]
            if breaks.size:
                p = p[breaks[-1] + 1 :]
                if len(p) < cfg.min_pbvs_samples:
                    return unknown
        span_p = float(p[-1, 0] - p[0, 0])
        span_g = float(g[-1, 0] - g[0, 0])
        min_span = cfg.min_span_share * cfg.window_s
        if span_p < min_span or span_g < min_span or t_s - p[-1, 0] > cfg.max_gap_s:
            return unknown
        tc_p = p[:, 0] - p[:, 0].mean()
        sxx = float(tc_p @ tc_p)
        centred = p[:, 1:3] - p[:, 1:3].mean(axis=0)
        slope = tc_p @ centred / sxx
        resid = centred - np.outer(tc_p, slope)
        s2 = float(np.sum(resid * resid)) / (2.0 * (len(p) - 2))  # per axis, both axes pooled
        tc_g = g[:, 0] - g[:, 0].mean()
        v_mean = g[:, 1:3].mean(axis=0)
        accel = tc_g @ (g[:, 1:3] - v_mean) / float(tc_g @ tc_g)
        # The slope is the velocity at the positions' mean time: the GNSS's, read off its own line there.
        v_gnss = v_mean + accel * float(p[:, 0].mean() - g[:, 0].mean())
        dv = v_gnss - slope
        n_eff = min(float(len(p)), span_p / cfg.error_correlation_s) if cfg.error_correlation_s > 0.0 else len(p)
        var = (
            float(g[:, 3].mean()) / len(g)
            + 12.0 * s2 / (max(n_eff, 2.0) * span_p**2)
            + cfg.sigma_m_s**2
            + (float(np.hypot(*accel)) * cfg.latency_s) ** 2
        )
        if not (math.isfinite(var) and var > 0.0 and np.all(np.isfinite(dv))):
            return unknown
        return (float(dv[0]), float(dv[1])), var


def slope_z2(t_s: np.ndarray, d_ne_m: np.ndarray, sigma_rate_m_s: float, lag_spread_m: float = 0.0) -> float:
    """``z_r^2`` of the least-squares slope of ``d_ne_m`` (n x 2) over ``t_s`` (module docstring); NaN if unfit."""
    n = t_s.size
    if n < 3:
        return math.nan
    tc = t_s - t_s.mean()
    sxx = float(tc @ tc)
    span_s = float(t_s[-1] - t_s[0])
    if sxx <= 0.0 or span_s <= 0.0:
        return math.nan
    dc = d_ne_m - d_ne_m.mean(axis=0)
    slope = tc @ dc / sxx  # per axis, m/s
    resid = dc - np.outer(tc, slope)
    s2 = float(np.sum(resid * resid)) / (2.0 * (n - 2))  # residual variance per axis, both axes pooled
    var = s2 / sxx + sigma_rate_m_s**2 + (lag_spread_m / span_s) ** 2
    if not (math.isfinite(var) and var > 0.0):
        return math.nan
    return float(slope @ slope) / var


def normalised_distance_sq(d_ne_m: ArrayLike, cov_pbvs_ne_m2: ArrayLike, gnss_var_m2: float) -> float:
    """``d^T (P + gnss_var I)^-1 d`` for a 2-vector ``d`` and a 2x2 ``P``; NaN if it is not finite/positive."""
    d = np.asarray(d_ne_m, dtype=float).reshape(2)
    S = np.asarray(cov_pbvs_ne_m2, dtype=float).reshape(2, 2) + gnss_var_m2 * np.eye(2)
    S = 0.5 * (S + S.T)
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(S)) and det > 0.0 and S[0, 0] > 0.0):
        return math.nan
    # 2x2 inverse written out: [[d, -b], [-c, a]] / det.
    return float((S[1, 1] * d[0] ** 2 - 2.0 * S[0, 1] * d[0] * d[1] + S[0, 0] * d[1] ** 2) / det)


class Cusum:
    """Page's one-sided CUSUM of clipped, time-weighted ``z^2 - k`` (module docstring)."""

    def __init__(self, config: CusumConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.s = 0.0
        self.t_s: float | None = None
        self.zero_t_s: float | None = None  # the last time S was 0: the change-point estimate
        self.last_z2 = math.nan

    def update(self, t_s: float, z2: float) -> float:
        """Absorb one normalised distance squared at ``t_s``; returns S. NaN ``z2`` is ignored."""
        if not math.isfinite(z2) or z2 < 0.0:
            return self.s
        cfg = self.config
        # The first sample only starts the clock, and so does the first after a gap: a gap is no evidence.
        gap = self.t_s is None or t_s - self.t_s > cfg.dt_max_s
        dt = 0.0 if gap else max(t_s - self.t_s, 0.0)
        self.t_s = t_s if self.t_s is None else max(self.t_s, t_s)
        self.last_z2 = z2
        self.s = min(cfg.cap, max(0.0, self.s + (min(z2, cfg.z2_max) - cfg.k) * dt))
        if self.s == 0.0 or self.zero_t_s is None:
            self.zero_t_s = t_s
        return self.s

    @property
    def level(self) -> IntegrityLevel:
        if self.s >= self.config.h:
            return IntegrityLevel.ALARM
        if self.s >= self.config.h_watch:
            return IntegrityLevel.WATCH
        return IntegrityLevel.OK


@dataclass(frozen=True, slots=True)
class IntegrityInput:
    """One GNSS sample against PBVS at the same time: N/E difference GNSS - PBVS (m) and both covariances.

    ``dv_ne_m_s`` (GNSS minus PBVS velocity over a window, :class:`VelocityWindow`) and
    ``vel_var_m2_s2`` (its variance per axis) are NaN where one side has no velocity.
    """

    t_s: float
    d_ne_m: tuple[float, float]
    cov_pbvs_ne_m2: tuple[float, float, float, float]
    gnss_var_m2: float
    dv_ne_m_s: tuple[float, float] = (math.nan, math.nan)
    vel_var_m2_s2: float = math.nan
    lag_m: float = 0.0  # |v| * the GNSS latency: the position lag a speed change moves d by


@dataclass(frozen=True, slots=True)
class IntegrityStatus:
    level: IntegrityLevel
    s_position: float
    s_velocity: float
    z2_position: float
    z2_velocity: float
    offset_m: float  # |GNSS - PBVS| of this sample
    drift_start_t_s: float | None  # when the suspect disagreement began (None while OK)
    cause: str  # "position", "velocity" or "drift rate" (highest relative to its h), "" while OK
    s_rate: float = 0.0
    z2_rate: float = math.nan
    velocity_offset_m_s: float = math.nan  # |GNSS - PBVS| velocity of this sample's window


class IntegrityTest:
    """The position, velocity and drift-rate CUSUMs together: the worst of them is the level."""

    def __init__(
        self,
        position: CusumConfig = POSITION_TEST,
        velocity: CusumConfig = VELOCITY_TEST,
        window_s: float = WINDOW_S,
        rate: RateTestConfig = RateTestConfig(),
    ) -> None:
        self.position = Cusum(position)
        self.velocity = Cusum(velocity)
        self.rate = Cusum(rate.cusum)
        self.rate_config = rate
        self.window_s = window_s
        self._window: collections.deque[tuple[float, np.ndarray, np.ndarray]] = collections.deque()
        self._rate_window: collections.deque[tuple[float, np.ndarray, float]] = collections.deque()
        self._z2_rate = math.nan

    def reset(self) -> None:
        self.position.reset()
        self.velocity.reset()
        self.rate.reset()
        self._window.clear()
        self._rate_window.clear()

    def _window_mean(self, sample: IntegrityInput) -> tuple[np.ndarray, np.ndarray]:
        """The mean difference over ``window_s`` of samples each clipped at the ``z2_max`` radius, and the mean covariance.

        The covariance is not divided by the count: the honest part of the difference (the GNSS
        bias) is correlated over far longer than the window, only the white part averages out.
        """
        cov = np.asarray(sample.cov_pbvs_ne_m2, dtype=float).reshape(2, 2) + sample.gnss_var_m2 * np.eye(2)
        d = np.asarray(sample.d_ne_m, dtype=float)
        z2 = normalised_distance_sq(d, cov, 0.0)
        if math.isfinite(z2) and z2 > self.position.config.z2_max:
            d = d * math.sqrt(self.position.config.z2_max / z2)  # one outlier moves the mean a little only
        window = self._window
        if window and sample.t_s - window[-1][0] > self.position.config.dt_max_s:
            window.clear()  # after a gap (GNSS bad or PBVS lost) the mean starts again
        window.append((sample.t_s, d, cov))
        while window and window[0][0] <= sample.t_s - self.window_s:
            window.popleft()
        return np.mean([w[1] for w in window], axis=0), np.mean([w[2] for w in window], axis=0)

    def _rate_sample(self, t_s: float, d: np.ndarray, lag_m: float, z2_position: float) -> float:
        """Add one (clipped) difference to the rate window; test the slope once the window is full enough."""
        cfg = self.rate_config
        window = self._rate_window
        if window and t_s - window[-1][0] > self.position.config.dt_max_s:
            window.clear()  # a slope across a gap would join two different spells
        window.append((t_s, d, lag_m if math.isfinite(lag_m) else 0.0))
        while window and window[0][0] <= t_s - cfg.window_s:
            window.popleft()
        self._z2_rate = math.nan
        if not cfg.enabled or len(window) < RATE_MIN_SAMPLES or t_s - window[0][0] < 0.75 * cfg.window_s:
            return math.nan
        lags = [w[2] for w in window]
        self._z2_rate = slope_z2(
            np.array([w[0] for w in window]),
            np.array([w[1] for w in window]),
            cfg.sigma_rate_m_s,
            max(lags) - min(lags),
        )
        gated = math.isfinite(z2_position) and z2_position >= cfg.position_z2_min
        self.rate.update(t_s, self._z2_rate if gated else 0.0)
        return self._z2_rate

    def update(self, sample: IntegrityInput) -> IntegrityStatus:
        self._z2_rate = math.nan
        d_mean, cov_mean = self._window_mean(sample)
        z2p = normalised_distance_sq(d_mean, cov_mean, 0.0)
        d_clipped = self._window[-1][1]
        self._rate_sample(sample.t_s, d_clipped, sample.lag_m, z2p)
        if len(self._window) >= WINDOW_MIN_SAMPLES:  # a mean of one or two is an outlier's word
            self.position.update(sample.t_s, z2p)
        z2v = math.nan
        if math.isfinite(sample.vel_var_m2_s2) and sample.vel_var_m2_s2 > 0.0:
            dv = np.asarray(sample.dv_ne_m_s, dtype=float)
            if np.all(np.isfinite(dv)):
                z2v = float(dv @ dv) / sample.vel_var_m2_s2
                self.velocity.update(sample.t_s, z2v)
        offset_v = float(math.hypot(*sample.dv_ne_m_s)) if math.isfinite(z2v) else math.nan
        return self.status(float(math.hypot(*sample.d_ne_m)), z2p, z2v, self._z2_rate, offset_v)

    def status(
        self,
        offset_m: float = math.nan,
        z2p: float = math.nan,
        z2v: float = math.nan,
        z2r: float = math.nan,
        velocity_offset_m_s: float = math.nan,
    ) -> IntegrityStatus:
        tests = (("position", self.position), ("velocity", self.velocity), ("drift rate", self.rate))
        order = [IntegrityLevel.OK, IntegrityLevel.WATCH, IntegrityLevel.ALARM]
        level = max((c.level for _, c in tests), key=order.index)
        cause, worst = max(tests, key=lambda item: item[1].s / item[1].config.h)
        suspect = level is not IntegrityLevel.OK
        starts = [c.zero_t_s for _, c in tests if c.level is not IntegrityLevel.OK and c.zero_t_s is not None]
        return IntegrityStatus(
            level=level,
            s_position=self.position.s,
            s_velocity=self.velocity.s,
            z2_position=z2p,
            z2_velocity=z2v,
            offset_m=offset_m,
            drift_start_t_s=min(starts) if starts else None,
            cause=cause if suspect and worst.s > 0.0 else "",
            s_rate=self.rate.s,
            z2_rate=z2r,
            velocity_offset_m_s=velocity_offset_m_s,
        )


__all__ = [
    "POSITION_TEST",
    "RATE_TEST",
    "VELOCITY_TEST",
    "Cusum",
    "CusumConfig",
    "IntegrityInput",
    "IntegrityLevel",
    "IntegrityStatus",
    "IntegrityTest",
    "RateTestConfig",
    "VelocityWindow",
    "VelocityWindowConfig",
    "normalised_distance_sq",
    "slope_z2",
]

"""Height of the camera above the landmark: ISA barometer + GNSS/take-off reference + PnP range,
optionally driven by the gimbal IMU's vertical specific force.

A Kalman filter on ``[h, v_up, b, b_dot, b_a, k_w]`` (height, its rate, the baro bias and its drift,
the vertical acceleration input's bias, the propellers' wash: baro error per m/s of horizontal
speed, constant, prior ``baro_wash_sigma_m_per_m_s``); each estimate also reports the height's coupling to the
tilt error a range brings in. Without accelerometer samples the FC's vertical velocity, where it
comes, is the height's input instead: ``v_up`` is then the part of the rate the FC's velocity
misses (its error, a first-order Gauss-Markov process of ``fc_velocity_sigma_m_s`` over
``fc_velocity_correlation_s``), not the rate itself. The model and its measurements:
docs/estimation.md, "Height".
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from pbvs_companion.config.estimation import HeightConfig
from pbvs_companion.messages import BaroSample, GnssReport, HeightEstimate
from pbvs_companion.model.atmosphere import GRAVITY_M_S2, pressure_altitude_m

_NS = 1_000_000_000
_DIM = 6
# Furthest an estimate is extrapolated back in time (a frame's exposure precedes its arrival).
_MAX_BACKWARD_NS = 1_000_000_000
# The FC's velocity comes at 10 Hz: a line through two samples is carried on at most this far past
# the newest (a manoeuvre's 1 m/s^2 changing within it leaves the line a few cm/s off), and two
# samples further apart are not joined.
_VELOCITY_MAX_GAP_NS = 500_000_000
_VELOCITY_HISTORY_NS = 2_000_000_000  # longer than an estimate's step back, with margin
# Once the FC's velocity error has been taken as known to its sigma, it is not taken so again for
# this many correlation times (a gap in the FC's stream would otherwise count one error twice).
_VELOCITY_PRIOR_AGAIN_TAU = 3.0


class _VelocityLine:
    """The FC's vertical velocity (up positive) as a line through its samples: between two
    interpolated, past the newest carried on along the newest two (``_VELOCITY_MAX_GAP_NS``)."""

    __slots__ = ("samples",)

    def __init__(self) -> None:
        self.samples: deque[tuple[int, float]] = deque()

    def add(self, t_ns: int, v_up_m_s: float) -> bool:
        """Keep one sample; False (ignored) when not newer than the newest."""
        if self.samples and t_ns <= self.samples[-1][0]:
            return False
        self.samples.append((t_ns, v_up_m_s))
        while t_ns - self.samples[0][0] > _VELOCITY_HISTORY_NS and len(self.samples) > 2:
            self.samples.popleft()
        return True

    def reach_ns(self) -> int:
        """The line's end: the newest sample carried on for ``_VELOCITY_MAX_GAP_NS``."""
        return self.samples[-1][0] + _VELOCITY_MAX_GAP_NS

    def covers(self, t_ns: int) -> bool:
        """Whether the line is known at ``t_ns``: two samples around it, or the newest two just before it."""
        s = self.samples
        if len(s) < 2 or t_ns < s[0][0] or t_ns - s[-1][0] > _VELOCITY_MAX_GAP_NS:
            return False
        if t_ns >= s[-1][0]:
            return s[-1][0] - s[-2][0] <= _VELOCITY_MAX_GAP_NS
        k = bisect.bisect_right(s, t_ns, key=lambda x: x[0])
        return s[k][0] - s[k - 1][0] <= _VELOCITY_MAX_GAP_NS

    def at(self, t_ns: int) -> float:
        """The line's value at ``t_ns`` (held at the first sample before it; check :meth:`covers`)."""
        s = self.samples
        if t_ns <= s[0][0]:
            return s[0][1]
        k = min(max(bisect.bisect_right(s, t_ns, key=lambda x: x[0]), 1), len(s) - 1)
        (ta, va), (tb, vb) = s[k - 1], s[k]
        return va + (vb - va) * (t_ns - ta) / (tb - ta)

    def integral_m(self, a_ns: int, b_ns: int) -> float:
        """``integral of v dt`` from ``a_ns`` to ``b_ns`` (m; negative for ``b_ns < a_ns``): exact
        for the piecewise-linear line, so a trapezoid over each piece."""
        if b_ns < a_ns:
            return -self.integral_m(b_ns, a_ns)
        if b_ns == a_ns:
            return 0.0
        inner = [t for t, _ in self.samples if a_ns < t < b_ns]
        knots = [a_ns, *inner, b_ns]
        values = [self.at(t) for t in knots]
        return sum(0.5 * (values[i] + values[i + 1]) * (knots[i + 1] - knots[i]) / _NS for i in range(len(knots) - 1))


class _KalmanState:
    """The filter's state ``x`` (6x1), covariance ``P`` and the last update's gain ``K`` (6x1).

    The linear Kalman filter in filterpy's symbols and steps (``KalmanFilter.predict`` and its
    Joseph-form ``update``), for this filter's one scalar measurement at a time: filterpy's
    general code cost most of the barometer's path on the daemon's serial-read loop, in copies
    and 1x1 inverses.
    """

    __slots__ = ("K", "P", "x")

    def __init__(self) -> None:
        self.x = np.zeros((_DIM, 1))
        self.P = np.eye(_DIM)
        self.K = np.zeros((_DIM, 1))

    def predict(self, F: np.ndarray, B: np.ndarray, Q: np.ndarray) -> None:
        """(1) x = F x + B u, u = 1;  (2) P = F P F' + Q."""
        self.x = F @ self.x + B
        self.P = F @ self.P @ F.T + Q

    def update(self, z: float, H: np.ndarray, R: float) -> np.ndarray:
        """One scalar measurement ``z = H x + v``, ``var(v) = R``; returns ``A = I - K H``.

        (3) y = z - H x;  (4) S = H P H' + R;  (5) K = P H' / S;  (6) x = x + K y;
        (7) P = (I - K H) P (I - K H)' + K R K' (Joseph: symmetric and positive in rounding).
        """
        PHt = self.P @ H
        S = float(H @ PHt) + R
        K = PHt / S
        y = z - float(H @ self.x[:, 0])
        self.x = self.x + (K * y)[:, None]
        A = np.eye(_DIM) - np.outer(K, H)
        self.P = A @ self.P @ A.T + np.outer(K, K) * R
        self.K = K[:, None]
        return A


class _AccelIntegral:
    """Integrals of the up-acceleration input since the last filter step (see the module docstring)."""

    __slots__ = ("aided_s", "cursor_ns", "p1_s2", "p_m", "v1_s", "v_m_s")

    def __init__(self, cursor_ns: int) -> None:
        self.p_m = 0.0
        self.v_m_s = 0.0
        self.p1_s2 = 0.0
        self.v1_s = 0.0
        self.aided_s = 0.0
        self.cursor_ns = cursor_ns

    def copy(self) -> _AccelIntegral:
        out = _AccelIntegral(self.cursor_ns)
        out.p_m, out.v_m_s, out.p1_s2, out.v1_s, out.aided_s = self.p_m, self.v_m_s, self.p1_s2, self.v1_s, self.aided_s
        return out

    def advance(self, t_ns: int, accel_up_m_s2: float | None, held_until_ns: int) -> None:
        """Integrate ``accel_up_m_s2`` (held) up to ``min(t_ns, held_until_ns)``, then zero to ``t_ns``."""
        if t_ns <= self.cursor_ns:
            return
        aided_end_ns = min(t_ns, held_until_ns) if accel_up_m_s2 is not None else self.cursor_ns
        tau = max(0.0, (aided_end_ns - self.cursor_ns) / _NS)
        if tau > 0.0:
            a = accel_up_m_s2 if accel_up_m_s2 is not None else 0.0
            self.p_m += self.v_m_s * tau + 0.5 * a * tau * tau
            self.v_m_s += a * tau
            self.p1_s2 += self.v1_s * tau + 0.5 * tau * tau
            self.v1_s += tau
            self.aided_s += tau
        rest = (t_ns - self.cursor_ns) / _NS - tau
        if rest > 0.0:
            self.p_m += self.v_m_s * rest
            self.p1_s2 += self.v1_s * rest
        self.cursor_ns = t_ns


class HeightEstimator:
    """Kalman filter of the camera's height above the landmark (see the module docstring)."""

    def __init__(self, config: HeightConfig, landmark_alt_m: float) -> None:
        self.config = config
        self.landmark_alt_m = landmark_alt_m
        self.kf = _KalmanState()
        self.t_ns: int | None = None
        self._last_gnss_t_ns: int | None = None
        self.referenced = False
        self.rejected_pnp = 0
        self._accel_up_m_s2: float | None = None
        self._accel_t_ns = 0
        self._integral: _AccelIntegral | None = None
        # Consider analysis (module docstring): the state error per radian of tilt error, and the
        # covariance of the error independent of it.
        self._tilt_s = np.zeros(_DIM)
        self._P_ind = np.zeros((_DIM, _DIM))
        self._velocity = _VelocityLine()
        # True while the FC's velocity is the input: v_up is then its error (module docstring).
        self._velocity_input = False
        self._input_v_m_s = 0.0  # the input's value at t_ns, while it is the input
        self._velocity_prior_t_ns: int | None = None
        self._velocity_left_ns: int | None = None

    # --- process model --------------------------------------------------------------------------

    def _start(self, t_ns: int, baro_height_m: float) -> None:
        cfg = self.config
        self.kf.x = np.array([[baro_height_m], [0.0], [0.0], [0.0], [0.0], [0.0]])
        self.kf.P = np.diag(
            [
                cfg.baro_bias_prior_m**2,
                1.0,
                cfg.baro_bias_prior_m**2,
                (1.0 / 600.0) ** 2,
                cfg.accel_bias_prior_m_s2**2,
                cfg.baro_wash_sigma_m_per_m_s**2,
            ]
        )
        # h and b start fully correlated: only their sum is known from the first pressure.
        self.kf.P[0, 2] = self.kf.P[2, 0] = -(cfg.baro_bias_prior_m**2) + cfg.baro_noise_m**2
        self._P_ind = self.kf.P.copy()
        self._tilt_s = np.zeros(_DIM)
        self.t_ns = t_ns
        self._integral = _AccelIntegral(t_ns)
        self._velocity_input = False

    def _held_until_ns(self) -> int:
        return self._accel_t_ns + round(self.config.accel_timeout_s * _NS)

    def _transition(self, t_ns: int, integral: _AccelIntegral) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(F, B, Q)`` from the last filter step to ``t_ns`` (``integral`` already advanced there)."""
        assert self.t_ns is not None
        cfg = self.config
        dt = (t_ns - self.t_ns) / _NS
        F = np.eye(_DIM)
        F[0, 1] = dt
        F[2, 3] = dt
        F[0, 4] = -integral.p1_s2
        F[1, 4] = -integral.v1_s
        B = np.zeros((_DIM, 1))
        B[0, 0], B[1, 0] = integral.p_m, integral.v_m_s
        aided = min(integral.aided_s, dt)
        # Velocity random walk: the accelerometer's noise while aided, the manoeuvres otherwise;
        # with the FC's velocity as the input, its error's (mean-reverting to the FC's velocity).
        q_hv = cfg.accel_noise_psd_m2_s3 * aided + self._rate_psd_m2_s3() * (dt - aided)
        if self._velocity_input:
            # The first accelerometer sample ends the input at the next step; until then its
            # integral would count the same motion twice.
            tau = cfg.fc_velocity_correlation_s
            keep = math.exp(-dt / tau)
            F[0, 1], F[1, 1], F[0, 4], F[1, 4] = tau * (1.0 - keep), keep, 0.0, 0.0
            B[0, 0], B[1, 0] = self._velocity.integral_m(self.t_ns, t_ns), 0.0
            q_hv = self._rate_psd_m2_s3() * dt
        qd, qb = cfg.baro_drift_psd_m2_s3, cfg.baro_bias_psd_m2_s
        # Element by element: this runs at every barometer sample, and temporaries cost more here.
        Q = np.zeros((_DIM, _DIM))
        Q[0, 0], Q[1, 1] = q_hv * dt**2 / 3.0, q_hv
        Q[0, 1] = Q[1, 0] = q_hv * dt / 2.0
        Q[2, 2], Q[3, 3] = qd * dt**3 / 3.0 + qb * dt, qd * dt
        Q[2, 3] = Q[3, 2] = qd * dt**2 / 2.0
        # The input bias wanders (temperature; the camera-frame bias projects differently as the
        # gimbal turns), but never beyond its prior.
        Q[4, 4] = min(cfg.accel_bias_psd_m2_s5 * dt, max(0.0, cfg.accel_bias_prior_m_s2**2 - self.kf.P[4, 4]))
        return F, B, Q

    def _rate_psd_m2_s3(self) -> float:
        """PSD of ``v_up``'s random walk without accelerometer samples."""
        cfg = self.config
        if self._velocity_input:
            # A first-order Gauss-Markov error of sigma s over tau: increments of PSD 2 s^2 / tau.
            return 2.0 * cfg.fc_velocity_sigma_m_s**2 / cfg.fc_velocity_correlation_s
        return cfg.vertical_accel_psd_m2_s3

    def _choose_input(self) -> None:
        """At ``t_ns``, before a step: the FC's velocity becomes the input, or stops being it."""
        assert self.t_ns is not None
        cfg = self.config
        # Only on a gimbal without an accelerometer: a board that has one keeps its own model
        # through a gap in its samples, as before.
        wanted = cfg.fc_velocity_input and self._accel_up_m_s2 is None and self._velocity.covers(self.t_ns)
        if wanted == self._velocity_input:
            return
        if not wanted:
            self._leave_velocity_input()
            return
        v_m_s = self._velocity.at(self.t_ns)
        self.kf.x[1, 0] -= v_m_s
        self._input_v_m_s = v_m_s
        self._velocity_input = True
        again_ns = _VELOCITY_PRIOR_AGAIN_TAU * cfg.fc_velocity_correlation_s * _NS
        if (
            self._velocity_prior_t_ns is None
            or self._velocity_left_ns is None
            or self.t_ns - self._velocity_left_ns > again_ns
        ):
            # The FC's velocity is good to its sigma: that is a measurement of its error, zero.
            self._update(0.0, np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]), cfg.fc_velocity_sigma_m_s**2)
            self._velocity_prior_t_ns = self.t_ns

    def _leave_velocity_input(self) -> None:
        # v_up is the rate again: the input's value plus its error.
        self.kf.x[1, 0] += self._input_v_m_s
        self._velocity_input = False
        self._velocity_left_ns = self.t_ns

    def _predict(self, t_ns: int) -> None:
        assert self.t_ns is not None
        if t_ns <= self.t_ns:
            return
        self._choose_input()
        if self._velocity_input:
            # The line is not carried on past its reach: a longer step leaves the input there.
            reach_ns = self._velocity.reach_ns()
            if t_ns > reach_ns:
                if reach_ns > self.t_ns:
                    self._step(reach_ns)
                self._leave_velocity_input()
        self._step(t_ns)

    def _step(self, t_ns: int) -> None:
        assert self.t_ns is not None
        assert self._integral is not None
        self._integral.advance(t_ns, self._accel_up_m_s2, self._held_until_ns())
        F, B, Q = self._transition(t_ns, self._integral)
        self.kf.predict(F, B, Q)
        self._P_ind = F @ self._P_ind @ F.T + Q
        self._tilt_s = F @ self._tilt_s
        self.t_ns = t_ns
        self._integral = _AccelIntegral(t_ns)
        if self._velocity_input:
            self._input_v_m_s = self._velocity.at(t_ns)

    def _update(
        self, z: float, H: np.ndarray, var: float, tilt_g: float = 0.0, independent_var: float | None = None
    ) -> None:
        """One scalar update; ``tilt_g`` and ``independent_var`` split ``var`` for the consider analysis."""
        A = self.kf.update(z, H, var)
        K = self.kf.K[:, 0]
        r_ind = var if independent_var is None else independent_var
        self._P_ind = A @ self._P_ind @ A.T + np.outer(K, K) * r_ind
        self._tilt_s = A @ self._tilt_s + K * tilt_g

    # --- inputs ---------------------------------------------------------------------------------

    def update_vertical_accel(self, t_ns: int, accel_down_m_s2: float) -> None:
        """One gimbal IMU sample's specific force along NED down (about -9.81 m/s^2 at rest).

        The daemon computes it per IMU sample as ``(R_nc @ accel_m_s2)[2]`` with the camera
        attitude at that sample's time. It is held until the next sample (at most
        ``accel_timeout_s``). Samples older than the last filter step only replace the held value.
        """
        if not math.isfinite(accel_down_m_s2):
            return
        if self._integral is not None:
            self._integral.advance(t_ns, self._accel_up_m_s2, self._held_until_ns())
        self._accel_up_m_s2 = -(accel_down_m_s2 + GRAVITY_M_S2)
        self._accel_t_ns = t_ns if self._integral is None else max(t_ns, self._integral.cursor_ns)

    def update_vertical_velocity(self, t_ns: int, v_up_m_s: float) -> None:
        """One FC velocity sample's vertical component (up positive), stamped on the host clock.

        The input while no accelerometer samples come. A sample that replaces the line the filter
        has already carried on past the previous newest moves the height by the difference of the
        two lines' integrals over that stretch: the input changed, the error did not.
        """
        if not math.isfinite(v_up_m_s):
            return
        line, t_f = self._velocity, self.t_ns
        newest_ns = line.samples[-1][0] if line.samples else None
        if not (self._velocity_input and t_f is not None and newest_ns is not None and t_f > newest_ns):
            line.add(t_ns, v_up_m_s)
            return
        before_m = line.integral_m(newest_ns, t_f)
        if line.add(t_ns, v_up_m_s):
            self.kf.x[0, 0] += line.integral_m(newest_ns, t_f) - before_m
            self._input_v_m_s = line.at(t_f)

    def update_baro(self, sample: BaroSample, horizontal_speed_m_s: float | None = 0.0) -> None:
        """Absorb one barometer sample (ISA, standard sea-level reference: the bias absorbs QNH),
        taken at ``horizontal_speed_m_s`` (the propellers' wash biases it in proportion).

        With the wash modelled, a sample at an unknown speed (None: no FC velocity) only moves the
        filter on: its wash is unknown, and a speed of 0 would teach the bias the wash.
        """
        baro_height = pressure_altitude_m(sample.pressure_pa) - self.landmark_alt_m
        if self.t_ns is None:
            self._start(sample.t_ns, baro_height)
            return
        self._predict(sample.t_ns)
        speed = horizontal_speed_m_s
        if speed is None or not math.isfinite(speed):
            if self.config.baro_wash_sigma_m_per_m_s > 0.0:
                return
            speed = 0.0
        self._update(baro_height, np.array([1.0, 0.0, 1.0, 0.0, 0.0, speed]), self.config.baro_noise_m**2)

    def update_gnss(self, report: GnssReport) -> bool:
        """Reference to the FC's GNSS altitude if the fix is good; True when used."""
        cfg = self.config
        if cfg.reference != "gnss" or self.t_ns is None:
            return False
        if report.fix_type < cfg.gnss_min_fix_type or not math.isfinite(report.alt_m):
            return False
        # GNSS altitude errors are correlated for tens of seconds (multipath, geometry): fed at 5 Hz
        # as if independent, their average would look decimetre-accurate and the filter would then
        # refuse the centimetre-accurate landmark ranges. One update per interval keeps it honest.
        if self._last_gnss_t_ns is not None and report.t_ns - self._last_gnss_t_ns < cfg.gnss_min_interval_s * 1e9:
            return False
        sigma = max(cfg.gnss_vertical_sigma_m, 1.5 * report.h_acc_m if math.isfinite(report.h_acc_m) else 0.0)
        self._last_gnss_t_ns = report.t_ns
        self._predict(report.t_ns)
        self._update(report.alt_m - self.landmark_alt_m, np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]), sigma**2)
        self.referenced = True
        return True

    def update_takeoff(self, t_ns: int, camera_above_ground_m: float = 0.0) -> bool:
        """On the ground at the configured take-off elevation: one reference measurement."""
        cfg = self.config
        if cfg.takeoff_elevation_m is None or self.t_ns is None:
            return False
        self._predict(t_ns)
        h = cfg.takeoff_elevation_m + camera_above_ground_m - self.landmark_alt_m
        self._update(h, np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]), cfg.takeoff_sigma_m**2)
        self.referenced = True
        return True

    def update_pnp_range(
        self,
        t_ns: int,
        range_m: float,
        sigma_range_m: float,
        ray_down_cosine: float,
        *,
        sigma_tilt_rad: float = 0.0,
    ) -> bool:
        """A solvePnP camera-landmark range along a ray whose unit vector has this down component.

        ``sigma_range_m`` is the range's own 1-sigma; ``sigma_tilt_rad`` the attitude's tilt
        1-sigma, which moves the ray's down-cosine (module docstring).
        """
        if self.t_ns is None or not (range_m > 0.0 and sigma_range_m > 0.0 and ray_down_cosine > 0.05):
            return False
        if not (math.isfinite(sigma_tilt_rad) and sigma_tilt_rad >= 0.0):
            return False
        self._predict(t_ns)
        H = np.array([1.0 / ray_down_cosine, 0.0, 0.0, 0.0, 0.0, 0.0])
        tan_phi = math.sqrt(max(0.0, 1.0 - ray_down_cosine**2)) / ray_down_cosine
        tilt_g = -range_m * tan_phi
        var = sigma_range_m**2 + (tilt_g * sigma_tilt_rad) ** 2
        innovation = range_m - float(H @ self.kf.x.ravel())
        S = float(H @ self.kf.P @ H) + var
        if innovation**2 > self.config.pnp_gate_sigma**2 * S:
            self.rejected_pnp += 1
            return False
        self._update(range_m, H, var, tilt_g=tilt_g, independent_var=sigma_range_m**2)
        self.referenced = True
        return True

    # --- output ---------------------------------------------------------------------------------

    @property
    def accel_aided(self) -> bool:
        """True while vertical-acceleration samples are arriving (within ``accel_timeout_s``)."""
        return self._accel_up_m_s2 is not None and self.t_ns is not None and self._held_until_ns() >= self.t_ns

    def estimate(self, t_ns: int) -> HeightEstimate | None:
        """Height at ``t_ns`` (propagated, not stored; back to 1 s before the last step); None until referenced."""
        if self.t_ns is None or self._integral is None or not self.referenced:
            return None
        x = self.kf.x.ravel()
        P = self.kf.P
        if t_ns < self.t_ns:
            # Before the last step (an exposure time): step back along the velocity.
            back_s = min(self.t_ns - t_ns, _MAX_BACKWARD_NS) / _NS
            back_t_ns = self.t_ns - round(back_s * _NS)
            h = float(x[0] - x[1] * back_s)
            if self._velocity_input:
                h -= self._velocity.integral_m(back_t_ns, self.t_ns)
            var = float(P[0, 0] - 2.0 * back_s * P[0, 1] + back_s**2 * P[1, 1])
            q = self.config.accel_noise_psd_m2_s3 if self.accel_aided else self._rate_psd_m2_s3()
            var += q * back_s**3 / 3.0
            row = np.zeros(_DIM)
            row[0], row[1] = 1.0, -back_s
            return self._estimate_at(back_t_ns, h, var, row, q * back_s**3 / 3.0)
        integral = self._integral.copy()
        integral.advance(t_ns, self._accel_up_m_s2, self._held_until_ns())
        if t_ns == self.t_ns:
            return self._estimate_at(t_ns, float(x[0]), float(P[0, 0]), np.eye(_DIM)[0], 0.0)
        # Row 0 of _transition's (F, B, Q) in floats: the servo reads this at its control rate and
        # the camera task several times a frame, and building the 5x5 matrices was most of its cost.
        cfg = self.config
        dt = (t_ns - self.t_ns) / _NS
        aided = min(integral.aided_s, dt)
        q_hv = cfg.accel_noise_psd_m2_s3 * aided + self._rate_psd_m2_s3() * (dt - aided)
        q00 = q_hv * (dt**2 / 3.0)
        row = (1.0, dt, 0.0, 0.0, -integral.p1_s2, 0.0)
        xs = x.ravel().tolist()
        h = _dot(row, xs) + integral.p_m
        if self._velocity_input:
            h += self._velocity.integral_m(self.t_ns, min(t_ns, max(self.t_ns, self._velocity.reach_ns())))
        var = _quadratic(row, P.tolist()) + q00
        return self._estimate_at(t_ns, h, var, row, q00)

    def _estimate_at(
        self, t_ns: int, h: float, var: float, row: np.ndarray | tuple[float, ...], q_var: float
    ) -> HeightEstimate:
        """The estimate with its consider split: ``row`` maps the state to the height at ``t_ns``."""
        row_list = row.tolist() if isinstance(row, np.ndarray) else row
        independent_var = _quadratic(row_list, self._P_ind.tolist()) + q_var
        return HeightEstimate(
            t_ns=t_ns,
            height_above_landmark_m=h,
            sigma_m=math.sqrt(max(0.0, var)),
            sigma_independent_m=math.sqrt(max(0.0, independent_var)),
            tilt_coupling_m_per_rad=_dot(row_list, self._tilt_s.ravel().tolist()),
        )


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return sum([x * y for x, y in zip(a, b, strict=True)])


def _quadratic(row: Sequence[float], M: Sequence[Sequence[float]]) -> float:
    """``row @ M @ row`` for a square ``M`` given as nested lists."""
    return sum([r * _dot(m, row) for r, m in zip(row, M, strict=True) if r != 0.0])

"""The vehicle's kinematic acceleration from the flight controller's velocity, for the AHRS.

The camera's accelerometer measures ``a - g``: with ``a`` from the FC's EKF velocity the AHRS
references its accelerometer to ``f - R_cn a`` instead of taking acceleration for tilt. Pure:
samples in, an estimate out; the caller passes host times (docs/estimation.md, "Attitude").
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

# The difference spans at least 0.15 s (a centimetre-per-second quantum over 0.15 s is 0.07 m/s^2
# of noise); a gap longer than 1 s restarts it. An acceleration beyond 8 m/s^2 is not a
# multirotor's: it is dropped (a velocity reset in the EKF, a glitch) and counted.
_MIN_INTERVAL_NS = 150_000_000
_MAX_INTERVAL_NS = 1_000_000_000
_MAX_ACCEL_M_S2 = 8.0


class VelocityDifferentiator:
    """Acceleration (NED, m/s^2) from velocity samples: a finite difference, low-passed at ``lowpass_hz``."""

    def __init__(self, *, lowpass_hz: float = 2.0) -> None:
        self.lowpass_hz = float(lowpass_hz)
        self._samples: list[tuple[int, NDArray[np.float64]]] = []
        self._accel: NDArray[np.float64] | None = None
        self._accel_t_ns: int | None = None
        self.rejected = 0
        self.last_span: tuple[int, int, NDArray[np.float64]] | None = None

    def reset(self) -> None:
        self._samples.clear()
        self.last_span = None
        self._accel = None
        self._accel_t_ns = None

    def update(self, t_ns: int, vel_ned_m_s: Sequence[float]) -> tuple[int, NDArray[np.float64]] | None:
        """Add one velocity sample; returns ``(t_ns, accel_ned)`` once there is an estimate.

        The estimate's time is the middle of the difference's span: that is the instant a finite
        difference measures.
        """
        v = np.asarray(vel_ned_m_s, dtype=np.float64)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            self.rejected += 1
            return None
        if self._samples and (t_ns <= self._samples[-1][0] or t_ns - self._samples[-1][0] > _MAX_INTERVAL_NS):
            if t_ns <= self._samples[-1][0]:
                self.rejected += 1
                return None
            self.reset()
        self._samples.append((t_ns, v))
        # Keep the newest sample that is at least min_interval_s older than this one, and nothing older.
        while len(self._samples) > 2 and t_ns - self._samples[1][0] >= _MIN_INTERVAL_NS:
            self._samples.pop(0)
        t0, v0 = self._samples[0]
        span_ns = t_ns - t0
        if span_ns < _MIN_INTERVAL_NS:
            return None
        raw = (v - v0) / (span_ns * 1e-9)
        if not np.linalg.norm(raw) <= _MAX_ACCEL_M_S2:
            # A step in the velocity (an EKF reset): differences across it mean nothing. Start
            # again from this sample.
            self.rejected += 1
            self.reset()
            self._samples.append((t_ns, v))
            return None
        # The raw difference is the exact mean acceleration over [t0, t_ns]: kept for a consumer
        # that can compare like with like (AhrsEstimator.set_external_acceleration_span).
        self.last_span = (t0, t_ns, raw)
        mid_ns = t0 + span_ns // 2
        if self._accel is None or self._accel_t_ns is None:
            self._accel = raw
        else:
            dt_s = max(0.0, (mid_ns - self._accel_t_ns) * 1e-9)
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.lowpass_hz * dt_s)
            self._accel = self._accel + alpha * (raw - self._accel)
        self._accel_t_ns = mid_ns
        return mid_ns, self._accel.copy()

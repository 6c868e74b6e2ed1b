"""The GNSS integrity guard: each GNSS fix against the PBVS estimate, its alarm latch and trust signal (pure).

:class:`IntegrityGuard` pairs a :class:`~pbvs_companion.messages.GnssReport` with the newest PBVS
estimate, feeds :class:`~pbvs_companion.estimation.integrity.IntegrityTest`, and holds the alarm
until GNSS has agreed again for the release dwell. ``trusted_for_learning`` is the one signal
everything that learns from GNSS reads (docs/integrity.md).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, replace

from pbvs_companion.clock import NS_PER_S
from pbvs_companion.config.fc import GnssMonitorConfig
from pbvs_companion.estimation.integrity import (
    VELOCITY_TEST,
    CusumConfig,
    IntegrityInput,
    IntegrityLevel,
    IntegrityStatus,
    IntegrityTest,
    RateTestConfig,
    VelocityWindow,
    VelocityWindowConfig,
)
from pbvs_companion.fc import encoders as enc
from pbvs_companion.fc.monitor import bad_reason
from pbvs_companion.messages import GnssReport, PositionEstimate

# GNSS_INTEGRITY (MAVLink development): GPS_SPOOFING_STATE / GPS_JAMMING_STATE value "detected".
GNSS_STATE_DETECTED = 3
# A GNSS_INTEGRITY report of spoofing or jamming holds this long without a newer one.
EXTERNAL_HOLD_NS = 5 * NS_PER_S
_UINT16_MAX = 0xFFFF
# Agreement with PBVS must be seen with no gap longer than this (a few frames lost is no gap).
AGREE_GAP_NS = 2 * NS_PER_S
# PBVS back after a blind spell this long (the landmark lost, the camera stalled) is not tested
# against the GNSS until its track has held this long: its first fixes, without a filter history,
# can be metres off with a small covariance, and an honest GNSS must not be convicted by them.
REACQUIRED_GAP_NS = 5 * NS_PER_S
REACQUIRED_SETTLE_NS = 2 * NS_PER_S
# The velocity window's N/E reference moves once PBVS is this far from it (a flat frame stays exact).
VELOCITY_ORIGIN_RADIUS_M = 1000.0


@dataclass(frozen=True, slots=True)
class IntegrityEvent:
    """The guard's level changed at ``t_ns`` (for the log and the simulator's report)."""

    t_ns: int
    level: IntegrityLevel
    offset_m: float
    reason: str


class IntegrityGuard:
    """Disagreement test, alarm latch (released after ``release_dwell_s`` of agreement) and trust signal."""

    def __init__(self, cfg: GnssMonitorConfig, pbvs_error_correlation_s: float | None = None) -> None:
        """``pbvs_error_correlation_s`` (``estimation.filter.error_correlation_s``): PBVS's positions
        carry one fix's information per that interval, which is what the slope of them can count."""
        self.cfg = cfg
        icfg = cfg.integrity
        position = CusumConfig(k=icfg.k, h_watch=icfg.h_watch, h=icfg.h_alarm, z2_max=icfg.z2_max)
        rate = RateTestConfig(
            cusum=CusumConfig(k=icfg.rate_k, h_watch=0.5 * icfg.rate_h_alarm, h=icfg.rate_h_alarm, z2_max=30.0),
            window_s=icfg.rate_window_s,
            sigma_rate_m_s=icfg.rate_sigma_m_s,
            enabled=icfg.rate_enabled,
            position_z2_min=icfg.rate_position_z2_min,
        )
        self.test = IntegrityTest(position, VELOCITY_TEST, icfg.window_s, rate)
        window = VelocityWindowConfig(
            window_s=icfg.velocity_window_s, sigma_m_s=icfg.velocity_sigma_m_s, latency_s=icfg.latency_s
        )
        if pbvs_error_correlation_s is not None:
            window = replace(window, error_correlation_s=pbvs_error_correlation_s)
        self.velocity = VelocityWindow(window)
        # PBVS positions for the velocity window, N/E from a reference that stays put for a while.
        self._velocity_origin: enc.GeoOrigin | None = None
        self._velocity_reset_counter: int | None = None
        self.status: IntegrityStatus = self.test.status()
        self.alarm_reason: str | None = None  # latched: the STATUSTEXT reason while PBVS holds for integrity
        self.drift_start_ns: int | None = None  # where learning rolls back to (None: nothing suspect)
        self.alarms = 0
        # PBVS must first have agreed with GNSS for arm_s: a PBVS that disagrees from the start (a
        # bad survey, a wrong calibration) is not proven, and never takes over on its own word.
        self.armed = False
        self.events: list[IntegrityEvent] = []
        self._agree_since_ns: int | None = None
        self._external: tuple[int, str] | None = None
        self._level = IntegrityLevel.OK
        self._last_pair_ns: int | None = None
        self._last_pair_ns_before: int | None = None
        self._armed_agree_ns = 0
        self._reacquired_ns: int | None = None  # PBVS's first estimate after its last blind spell
        self._history: collections.deque[PositionEstimate] = collections.deque(maxlen=64)
        self._pending: collections.deque[tuple[GnssReport, object]] = collections.deque(maxlen=32)

    # ----------------------------------------------------------------- inputs
    def remember(self, est: PositionEstimate) -> IntegrityStatus | None:
        """A new PBVS estimate: kept for pairing; GNSS fixes waiting for a PBVS estimate past their time are tested."""
        if enc.fix_is_usable(est):
            if self._history and est.t_ns - self._history[-1].t_ns > REACQUIRED_GAP_NS:
                self._reacquired_ns = est.t_ns
            self._history.append(est)
            self._remember_position(est)
        return self._drain()

    def _remember_position(self, est: PositionEstimate) -> None:
        """PBVS's position into the velocity window (N/E from a local reference; cleared on a filter jump)."""
        origin = self._velocity_origin
        n, e, _ = enc.ned_from_origin(est.lat_deg, est.lon_deg, 0.0, origin) if origin is not None else (0.0, 0.0, 0.0)
        if (
            origin is None
            or math.hypot(n, e) > VELOCITY_ORIGIN_RADIUS_M
            or est.reset_counter != self._velocity_reset_counter
        ):
            self._velocity_origin = enc.GeoOrigin(est.lat_deg, est.lon_deg, 0.0)
            self._velocity_reset_counter = est.reset_counter
            self.velocity.clear_pbvs()
            n, e = 0.0, 0.0
        self.velocity.add_pbvs(est.t_ns / NS_PER_S, (n, e))

    def check(self, report: GnssReport, gps_raw: object, est: PositionEstimate | None = None) -> IntegrityStatus | None:
        """Queue ``report`` for the test; test what can be paired now. Returns the newest status, None if none.

        A fix is paired with the PBVS estimates either side of its time (``latency_s`` before its
        arrival) once PBVS has one past it, else, after ``pair_window_s``, with the nearest one.
        """
        if est is not None and (not self._history or self._history[-1].t_ns < est.t_ns):
            self.remember(est)
        if not self.cfg.integrity.enabled or bad_reason(report, self.cfg) is not None:
            # No fix, or one the receiver itself calls bad: the DOP monitor's case, and no agreement.
            self._agree_since_ns = None
            return None
        self._pending.append((report, gps_raw))
        return self._drain(now_ns=report.t_ns)

    def _drain(self, now_ns: int | None = None) -> IntegrityStatus | None:
        icfg = self.cfg.integrity
        window_ns = round(icfg.pair_window_s * NS_PER_S)
        lag_ns = round(icfg.latency_s * NS_PER_S)
        newest = self._history[-1].t_ns if self._history else None
        status = None
        while self._pending:
            report, raw = self._pending[0]
            target_ns = report.t_ns - lag_ns
            waited = now_ns is not None and now_ns - report.t_ns >= window_ns
            if newest is None or (newest < target_ns and not waited):
                if waited:
                    self._pending.popleft()
                    self._unpaired(report.t_ns)
                    continue
                break
            self._pending.popleft()
            est = min(self._history, key=lambda e: abs(e.t_ns - target_ns))
            dt_ns = target_ns - est.t_ns
            settling = self._reacquired_ns is not None and est.t_ns - self._reacquired_ns < REACQUIRED_SETTLE_NS
            if abs(dt_ns) > window_ns or settling:
                self._unpaired(report.t_ns)
                continue
            status = self.test.update(self._pair(report, raw, est, dt_ns / NS_PER_S))
            self.status = status
            self._follow(report.t_ns, status)
        return status

    def _pair(self, report: GnssReport, gps_raw: object, est: PositionEstimate, dt_s: float) -> IntegrityInput:
        icfg = self.cfg.integrity
        vn, ve, _ = est.vel_ned_m_s
        speed = math.hypot(vn, ve) if math.isfinite(vn) and math.isfinite(ve) else 0.0
        n, e, _ = enc.ned_from_origin(report.lat_deg, report.lon_deg, 0.0, enc.GeoOrigin(est.lat_deg, est.lon_deg, 0.0))
        if math.isfinite(vn) and math.isfinite(ve):
            n, e = n - vn * dt_s, e - ve * dt_s  # PBVS carried to the GNSS sample's time
        sigma_g = max(report.h_acc_m if math.isfinite(report.h_acc_m) else math.inf, icfg.hacc_floor_m)
        if not math.isfinite(sigma_g):
            sigma_g = max(report.hdop * self.cfg.integrity.hacc_floor_m, icfg.hacc_floor_m)
        # Neither covariance holds the timing: the GNSS lag's uncertainty (taken as its size) and
        # PBVS's velocity error over the time it was carried.
        sigma_vel = est.sigma_vel_m_s if math.isfinite(est.sigma_vel_m_s) else 0.0
        gnss_var = sigma_g**2 + (speed * icfg.latency_s) ** 2 + (sigma_vel * dt_s) ** 2
        t_gnss_s = (report.t_ns - round(icfg.latency_s * NS_PER_S)) / NS_PER_S
        gnss_vel = _gps_raw_velocity(gps_raw)
        if gnss_vel is not None:
            vel_sigma, gnss_v_ne = gnss_vel
            self.velocity.add_gnss(t_gnss_s, gnss_v_ne, max(vel_sigma, icfg.vel_acc_floor_m_s))
        dv, vel_var = self.velocity.difference(t_gnss_s) if gnss_vel is not None else ((math.nan, math.nan), math.nan)
        lag_m = speed * icfg.latency_s
        return IntegrityInput(report.t_ns / NS_PER_S, (n, e), est.cov_ne_m2, gnss_var, dv, vel_var, lag_m)

    def external(self, t_ns: int, spoofing_state: int, jamming_state: int) -> None:
        """A GNSS_INTEGRITY report: spoofing or jamming detected by the receiver is a further trigger."""
        if spoofing_state == GNSS_STATE_DETECTED:
            self._external = (t_ns, "GNSS reports spoofing")
        elif jamming_state == GNSS_STATE_DETECTED:
            self._external = (t_ns, "GNSS reports jamming")
        else:
            self._external = None
        if self._external is not None:
            self._raise_alarm(t_ns, self._external[1])

    # ----------------------------------------------------------------- the latch
    def _follow(self, t_ns: int, status: IntegrityStatus) -> None:
        self._last_pair_ns_before, self._last_pair_ns = self._last_pair_ns, t_ns
        level = status.level
        if level is not IntegrityLevel.OK and self.drift_start_ns is None and status.drift_start_t_s is not None:
            # The CUSUM leaves zero once a drift shows above k, some time after it began.
            self.drift_start_ns = round((status.drift_start_t_s - self.cfg.integrity.rollback_s) * NS_PER_S)
        if level is IntegrityLevel.ALARM and self.alarm_reason is None and self.armed:
            self._raise_alarm(t_ns, alarm_text(status))
        agrees = level is IntegrityLevel.OK and status.z2_position <= self.cfg.integrity.agree_z2
        if not agrees:
            self._agree_since_ns = None
        elif self._agree_since_ns is None:
            self._agree_since_ns = t_ns
        if not self.armed:
            # Agreement adds up across the gaps of an intermittent lock; a disagreement starts it again.
            step_ns = 0 if self._last_pair_ns_before is None else t_ns - self._last_pair_ns_before
            self._armed_agree_ns = self._armed_agree_ns + min(step_ns, NS_PER_S // 2) if agrees else 0
            self.armed = self._armed_agree_ns >= self.cfg.integrity.arm_s * NS_PER_S
        if self._agree_since_ns is not None and t_ns - self._agree_since_ns >= self.cfg.release_dwell_s * NS_PER_S:
            if self.alarm_reason is not None and not self._external_active(t_ns):
                self._note(t_ns, IntegrityLevel.OK, status.offset_m, "GNSS agrees with PBVS again")
                self.alarm_reason = None
            if self.alarm_reason is None and level is IntegrityLevel.OK:
                self.drift_start_ns = None
        if level is not self._level and level is IntegrityLevel.WATCH:
            self._note(t_ns, level, status.offset_m, status.cause)
        self._level = level

    def _unpaired(self, t_ns: int) -> None:
        """A GNSS fix with no PBVS estimate to test it against: a gap of over AGREE_GAP_NS breaks the agreement."""
        if self._last_pair_ns is None or t_ns - self._last_pair_ns > AGREE_GAP_NS:
            self._agree_since_ns = None

    def _raise_alarm(self, t_ns: int, reason: str) -> None:
        if self.alarm_reason is None:
            self.alarms += 1
            self._note(t_ns, IntegrityLevel.ALARM, self.status.offset_m, reason)
        self.alarm_reason = reason
        self._agree_since_ns = None

    def _external_active(self, t_ns: int) -> bool:
        return self._external is not None and t_ns - self._external[0] < EXTERNAL_HOLD_NS

    def _note(self, t_ns: int, level: IntegrityLevel, offset_m: float, reason: str) -> None:
        if len(self.events) < 1024:  # a daemon runs for months: the first ones tell the story
            self.events.append(IntegrityEvent(t_ns, level, offset_m, reason))

    # ----------------------------------------------------------------- outputs
    def engage_reason(self, t_ns: int) -> str | None:
        """Why PBVS must hold the FC for integrity now (None: no integrity reason)."""
        if self.alarm_reason is not None and self._external is not None and not self._external_active(t_ns):
            self._external = None
        return self.alarm_reason

    @property
    def trusted_for_learning(self) -> bool:
        """False from the watch level on, and until the alarm is released: nothing learns from GNSS then."""
        if self.alarm_reason is not None:
            return False
        return not self.armed or self.status.level is IntegrityLevel.OK


def integrity_summary(guard: IntegrityGuard) -> dict[str, object]:
    """The guard's state for the status file (JSON-safe)."""
    st = guard.status
    offset = st.offset_m if math.isfinite(st.offset_m) else None
    return {
        "level": "alarm" if guard.alarm_reason is not None else st.level.value,
        "armed": guard.armed,
        "trusted_for_learning": guard.trusted_for_learning,
        "reason": guard.alarm_reason or "",
        "offset_m": None if offset is None else round(offset, 2),
        "cusum_position": round(st.s_position, 3),
        "cusum_velocity": round(st.s_velocity, 3),
        "cusum_rate": round(st.s_rate, 3),
        "alarms": guard.alarms,
    }


def alarm_text(status: IntegrityStatus) -> str:
    """The STATUSTEXT reason: how far the GNSS is off, and how fast where its velocity gave it away."""
    text = f"GNSS off by {status.offset_m:.0f} m"
    if status.cause == "velocity" and math.isfinite(status.velocity_offset_m_s):
        text += f", {status.velocity_offset_m_s:.1f} m/s"
    return text


def _gps_raw_velocity(gps_raw: object) -> tuple[float, tuple[float, float]] | None:
    """GPS_RAW_INT's horizontal velocity (m/s N, E) and its 1-sigma (vel_acc, else 0), or None if unknown."""
    if gps_raw is None:
        return None
    vel, cog = getattr(gps_raw, "vel", _UINT16_MAX), getattr(gps_raw, "cog", _UINT16_MAX)
    if _UINT16_MAX in (vel, cog):
        return None
    speed, course = vel / 100.0, math.radians(cog / 100.0)
    vel_acc_mm = getattr(gps_raw, "vel_acc", 0)
    sigma = vel_acc_mm / 1000.0 if vel_acc_mm not in (0, 0xFFFFFFFF) else 0.0
    return sigma, (speed * math.cos(course), speed * math.sin(course))


__all__ = ["GNSS_STATE_DETECTED", "IntegrityEvent", "IntegrityGuard", "integrity_summary"]

"""The integrity guard (fc/integrity.py) and its use by the GNSS monitor: engage on a drift, hold, release, trust."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from pbvs_companion.config.fc import GnssMonitorConfig
from pbvs_companion.estimation.integrity import IntegrityLevel
from pbvs_companion.fc.encoders import offset_position
from pbvs_companion.fc.integrity import GNSS_STATE_DETECTED, IntegrityGuard, integrity_summary
from pbvs_companion.fc.monitor import GnssMonitor
from pbvs_companion.messages import GnssReport, PositionEstimate

S = 1_000_000_000
LAT, LON = 26.054807, 119.198058
CFG = GnssMonitorConfig()
LAG_NS = round(CFG.integrity.latency_s * S)


def estimate(t_ns: int) -> PositionEstimate:
    return PositionEstimate(t_ns, LAT, LON, 15.0, (0.0, 0.0, 0.0), (0.04, 0.0, 0.0, 0.04), 0.3, 0.1, 0, True)


def report(t_ns: int, d_north_m: float, d_east_m: float, fix: int = 3) -> GnssReport:
    lat, lon = offset_position(LAT, LON, d_north_m, d_east_m)
    return GnssReport(t_ns, fix, 0.8, 1.0, 14, lat, lon, 15.0)


def fly(guard: IntegrityGuard, monitor: GnssMonitor, offsets, t0_s: float = 0.0, seed: int = 0):
    """5 Hz GNSS with white noise (0.5 m per axis) plus ``offsets(t_s)``; PBVS at the truth."""
    rng = np.random.default_rng(seed)
    transitions = []
    for i in range(10_000):
        t_s = t0_s + 0.2 * i
        off = offsets(t_s)
        if off is None:
            return transitions
        t_ns = round(t_s * S)
        n, e = rng.normal(0.0, 0.5, 2) + off
        rep = report(t_ns + LAG_NS, float(n), float(e))  # the fix arrives latency_s after its time
        guard.check(rep, None, estimate(t_ns))
        monitor.integrity_reason = guard.engage_reason(rep.t_ns)
        if (tr := monitor.update(rep)) is not None:
            transitions.append(tr)
    return transitions


def test_honest_gnss_never_alarms_and_stays_trusted():
    guard, monitor = IntegrityGuard(CFG), GnssMonitor(CFG)
    trs = fly(guard, monitor, lambda t: (0.0, 0.0) if t < 600 else None)
    assert trs == []
    assert guard.alarms == 0
    assert guard.trusted_for_learning


def test_a_drift_engages_with_its_offset_and_releases_after_agreement():
    guard, monitor = IntegrityGuard(CFG), GnssMonitor(CFG)

    def drift(t_s: float):
        if t_s >= 120.0:
            return None
        d = 0.5 * (t_s - 30.0) if 30.0 <= t_s < 80.0 else 0.0
        return (d / math.sqrt(2.0), d / math.sqrt(2.0))

    trusted = []
    rng_offsets = []

    def watching(t_s: float):
        off = drift(t_s)
        trusted.append((t_s, guard.trusted_for_learning))
        rng_offsets.append(off)
        return off

    trs = fly(guard, monitor, watching)
    assert [t.engaged for t in trs] == [True, False]
    engage, release = trs
    assert engage.reason.startswith("GNSS off by ")
    assert 30.0 < engage.t_ns / S < 36.0  # within 6 s at 0.5 m/s: under 3 m
    assert int(engage.reason.split()[3]) <= 3
    assert engage.text().startswith("PBVS engaged: GNSS off by")
    assert release.t_ns / S >= 80.0 + CFG.release_dwell_s  # the drift's end, then the agreement dwell
    # Learning stopped before the alarm, from the watch level on, and the change point is the drift's start.
    first_untrusted = next(t for t, ok in trusted if not ok)
    assert first_untrusted <= engage.t_ns / S
    assert guard.events[0].level is IntegrityLevel.WATCH
    assert guard.trusted_for_learning  # released and agreeing at the end


def test_drift_start_is_where_learning_rolls_back_to():
    guard, monitor = IntegrityGuard(CFG), GnssMonitor(CFG)
    seen: list[int | None] = []

    def drift(t_s: float):
        if t_s >= 40.0:
            return None
        seen.append(guard.drift_start_ns)
        d = max(0.0, 0.5 * (t_s - 30.0))
        return (d, 0.0)

    fly(guard, monitor, drift)
    starts = [s for s in seen if s is not None]
    assert starts, "no change point was estimated"
    # The CUSUM left zero when the drift became visible; the rollback goes rollback_s before that.
    assert 30.0 - CFG.integrity.rollback_s <= starts[-1] / S <= 30.0


def test_external_spoofing_report_engages_and_holds():
    guard, monitor = IntegrityGuard(CFG), GnssMonitor(CFG)
    guard.external(round(1.0 * S), GNSS_STATE_DETECTED, 1)
    assert guard.engage_reason(round(1.0 * S)) == "GNSS reports spoofing"
    monitor.integrity_reason = guard.engage_reason(round(1.0 * S))
    tr = monitor.update(report(round(1.0 * S), 0.0, 0.0))
    assert tr is not None
    assert tr.engaged
    assert tr.reason == "GNSS reports spoofing"
    assert not guard.trusted_for_learning


def test_pair_needs_a_pbvs_estimate_close_in_time_and_a_fix():
    est = estimate(0)
    far = IntegrityGuard(CFG)
    far.check(report(round(3 * S), 50.0, 0.0), None, est)  # 3 s after PBVS's newest: waits for a newer one
    assert far.check(report(round(5 * S), 50.0, 0.0), None) is None  # ...and is dropped, unpaired
    assert far.test.position.t_s is None
    no_fix = IntegrityGuard(CFG)
    assert no_fix.check(report(LAG_NS, 50.0, 0.0, fix=1), None, est) is None
    paired = IntegrityGuard(CFG)
    status = paired.check(report(LAG_NS, 3.0, 4.0), None, est)
    assert status is not None
    assert status.offset_m == pytest.approx(5.0, abs=0.01)


def test_gps_raw_velocity_offset_alarms():
    guard, monitor = IntegrityGuard(CFG), GnssMonitor(CFG)
    still = SimpleNamespace(vel=0, cog=0, vel_acc=0)
    raw = SimpleNamespace(vel=300, cog=0, vel_acc=0)  # 3 m/s north, PBVS at rest
    for i in range(90):
        t_ns = round(i * 0.2 * S)
        guard.check(report(t_ns + LAG_NS, 0.0, 0.0), raw if i >= 60 else still, estimate(t_ns))
    assert guard.alarm_reason is not None
    assert guard.status.cause == "velocity"
    monitor.integrity_reason = guard.alarm_reason
    assert monitor.update(report(round(6 * S), 0.0, 0.0)) is not None


def _fly_moving(guard: IntegrityGuard, filter_velocity_n_m_s: float, spoof_n_m_s: float, until_s: float = 60.0):
    """PBVS at 30 Hz on the truth (north at 1 m/s), its filter velocity ``filter_velocity_n_m_s``; GNSS
    at 5 Hz on the truth, from 30 s dragged north at ``spoof_n_m_s``, its Doppler velocity too."""
    rng = np.random.default_rng(5)
    alarm_s = None
    for i in range(round(until_s * 30)):
        t_s = i / 30.0
        t_ns = round(t_s * S)
        lat, lon = offset_position(LAT, LON, 1.0 * t_s + float(rng.normal(0.0, 0.02)), float(rng.normal(0.0, 0.02)))
        est = PositionEstimate(
            t_ns, lat, lon, 15.0, (filter_velocity_n_m_s, 0.0, 0.0), (0.04, 0.0, 0.0, 0.04), 0.3, 0.1, 0, True
        )
        guard.remember(est)
        if i % 6 == 0:
            drift_s = max(0.0, t_s - 30.0)
            n, e = rng.normal(0.0, 0.5, 2) + np.array([1.0 * t_s + spoof_n_m_s * drift_s, 0.0])
            speed_m_s = 1.0 + (spoof_n_m_s if drift_s > 0.0 else 0.0) + float(rng.normal(0.0, 0.05))
            raw = SimpleNamespace(vel=round(speed_m_s * 100), cog=0, vel_acc=0)
            guard.check(report(t_ns + LAG_NS, float(n), float(e)), raw)
            if alarm_s is None and guard.alarm_reason is not None:
                alarm_s = t_s
    return alarm_s


def test_a_spoofed_velocity_is_seen_against_pbvs_positions_not_its_filter_velocity():
    # The filter fuses the FC's EKF velocity, which follows the spoofed GNSS: it says 1.5 m/s, as the
    # GNSS does. The slope of the PBVS positions says 1.0, and the velocity test believes that.
    guard = IntegrityGuard(CFG)
    alarm_s = _fly_moving(guard, filter_velocity_n_m_s=1.5, spoof_n_m_s=0.5)
    assert alarm_s is not None
    assert 30.0 < alarm_s < 32.5  # the position tests alone need about 3 s here (0.5 m/s, 0.5 m noise)
    assert guard.events[0].reason == "velocity"  # the watch level: learning stopped on the velocity
    assert guard.alarm_reason is not None
    assert guard.alarm_reason.endswith(", 0.5 m/s")


def test_an_honest_gnss_is_not_convicted_by_a_filter_velocity_that_is_off():
    guard = IntegrityGuard(CFG)
    assert _fly_moving(guard, filter_velocity_n_m_s=1.5, spoof_n_m_s=0.0) is None
    assert guard.status.s_velocity == 0.0


def test_fix_loss_engages_at_once_after_a_release_and_repeats_lengthen_the_release_dwell():
    cfg = GnssMonitorConfig(engage_dwell_s=0.5, min_dwell_s=3.0, release_dwell_s=5.0)
    mon = GnssMonitor(cfg)
    t = 0.0
    trs = []

    def feed(duration_s: float, fix: int) -> None:
        nonlocal t
        end = t + duration_s
        while t < end:
            if (tr := mon.update(report(round(t * S), 0.0, 0.0, fix=fix))) is not None:
                trs.append(tr)
            t = round(t + 0.2, 6)

    feed(2.0, 3)
    feed(3.0, 1)  # loss: engaged after 0.5 s
    feed(5.4, 3)  # good: released after 5 s
    assert [tr.engaged for tr in trs] == [True, False]
    released = trs[-1].t_ns / S
    feed(0.2, 3)
    feed(3.0, 1)  # a loss 0.4 s after the release: engaged 0.5 s into it, minimum dwell or not
    assert trs[-1].engaged
    assert trs[-1].t_ns / S - released < 3.0
    assert mon.release_dwell_s() == pytest.approx(2 * cfg.release_dwell_s)
    feed(8.0, 3)  # 8 s good: not yet released (the dwell is 10 s now)
    assert trs[-1].engaged
    feed(3.0, 3)
    assert not trs[-1].engaged


def test_the_boot_acquisition_is_not_a_flap_the_first_loss_after_it_keeps_the_plain_dwell():
    """No fix at power-on engages, the first fix releases: that is the receiver starting, not a
    jammer, so a loss 45 s later releases after the plain dwell (SITL: 10 s before this rule)."""
    cfg = GnssMonitorConfig(engage_dwell_s=0.5, min_dwell_s=3.0, release_dwell_s=5.0)
    mon = GnssMonitor(cfg)
    t, trs = 0.0, []
    for duration_s, fix in ((8.0, 0), (45.0, 3), (3.0, 1)):
        end = t + duration_s
        while t < end:
            if (tr := mon.update(report(round(t * S), 0.0, 0.0, fix=fix))) is not None:
                trs.append(tr)
            t = round(t + 0.2, 6)
    assert [tr.engaged for tr in trs] == [True, False, True]
    assert mon.release_dwell_s() == pytest.approx(cfg.release_dwell_s)


def test_a_pbvs_that_never_agreed_is_not_proven_and_never_takes_over():
    """PBVS 5 m off from the start (a bad survey): the GNSS stays trusted and nothing engages."""
    guard, monitor = IntegrityGuard(CFG), GnssMonitor(CFG)
    trs = fly(guard, monitor, lambda t: (5.0, 0.0) if t < 60 else None)
    assert trs == []
    assert not guard.armed
    assert guard.alarms == 0
    assert guard.trusted_for_learning
    assert guard.status.level is IntegrityLevel.ALARM  # the disagreement is seen, and only logged


def test_status_summary_says_why_and_is_json_safe():
    guard, monitor = IntegrityGuard(CFG), GnssMonitor(CFG)
    fly(guard, monitor, lambda t: (max(0.0, 0.5 * (t - 30.0)), 0.0) if t < 45 else None)
    summary = integrity_summary(guard)
    assert summary["level"] == "alarm"
    assert summary["armed"] is True
    assert summary["trusted_for_learning"] is False
    assert str(summary["reason"]).startswith("GNSS off by")
    assert summary["alarms"] == 1
    json.dumps(summary, allow_nan=False)


def test_a_fix_the_receiver_itself_calls_bad_is_left_to_the_dop_monitor():
    guard = IntegrityGuard(CFG)
    lat, lon = offset_position(LAT, LON, 40.0, 0.0)
    degraded = GnssReport(LAG_NS, 3, 15.0, 12.0, 5, lat, lon, 15.0)
    assert guard.check(degraded, None, estimate(0)) is None
    assert guard.test.position.t_s is None


def test_an_intermittent_lock_still_arms_on_its_agreement_added_up():
    """PBVS fixes 1 s in every 3 (a landmark at the edge of the view): 10 s of agreement arm the test."""
    guard = IntegrityGuard(CFG)
    for i in range(200):
        t_s = 0.2 * i
        if int(t_s) % 3:
            continue
        t_ns = round(t_s * S)
        guard.check(report(t_ns + LAG_NS, 0.3, 0.0), None, estimate(t_ns))
    assert guard.armed


def test_pbvs_back_from_a_blind_spell_is_not_tested_until_its_track_has_held():
    """An honest GNSS; PBVS lost for 30 s, then back 4 m off for its first 1.5 s (its first fixes
    without a filter history), then right: no alarm, and the test runs again once it has held."""
    from pbvs_companion.fc.integrity import REACQUIRED_SETTLE_NS

    guard = IntegrityGuard(CFG)
    rng = np.random.default_rng(3)

    def pbvs(t_ns: int, off_north_m: float) -> PositionEstimate:
        lat, lon = offset_position(LAT, LON, off_north_m, 0.0)
        return PositionEstimate(t_ns, lat, lon, 15.0, (0.0, 0.0, 0.0), (0.04, 0.0, 0.0, 0.04), 0.3, 0.1, 0, True)

    def step(t_s: float, pbvs_off_m: float | None) -> None:
        t_ns = round(t_s * S)
        n, e = rng.normal(0.0, 0.5, 2)
        guard.check(
            report(t_ns + LAG_NS, float(n), float(e)), None, None if pbvs_off_m is None else pbvs(t_ns, pbvs_off_m)
        )

    for i in range(100):  # 20 s of agreement: armed
        step(0.2 * i, 0.0)
    assert guard.armed
    for i in range(100, 250):  # 30 s blind
        step(0.2 * i, None)
    back_s = 50.0
    for i in range(250, 400):
        t_s = 0.2 * i
        step(t_s, 4.0 if t_s < back_s + 1.5 else 0.0)
    assert guard.alarms == 0
    assert guard.status.level is IntegrityLevel.OK
    assert REACQUIRED_SETTLE_NS >= 1.5 * S  # the off fixes are all inside the settling time

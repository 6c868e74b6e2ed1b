"""The report: Table 2 statistics, lock, rate, latency, NEES and servo figures against hand values."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.report import (
    STAT_KEYS,
    RunTrace,
    build_report,
    engaged_intervals,
    format_report,
    lock_gaps,
    servo_step_metrics,
    summary_stats,
)

TOP_KEYS = {
    "scenario",
    "seed",
    "duration_s",
    "fixes",
    "lock_fraction",
    "lock_gaps_s",
    "first_detection_s",
    "first_lock_s",
    "frame_rate_hz",
    "latency_ms",
    "offset_north_m",
    "offset_east_m",
    "error_radius_m",
    "predicted_sigma_m",
    "nees_mean",
    "worst_error_over_sigma",
    "engaged_intervals_s",
}


def test_summary_stats_by_hand():
    s = summary_stats([3.0, 4.0, 0.0, 1.0, 2.0])
    assert s == {
        "mean": 2.0,
        "median": 2.0,
        "p75": 3.0,
        "p25": 1.0,
        "max": 4.0,
        "min": 0.0,
        "rmse": math.sqrt(30.0 / 5.0),
    }
    assert summary_stats([]) == dict.fromkeys(STAT_KEYS)
    assert summary_stats([np.nan, 2.0])["mean"] == 2.0


def test_engaged_intervals():
    t = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    on = [False, True, True, False, False, True, True]
    assert engaged_intervals(t, on, end_s=9.0) == [[1.0, 3.0], [5.0, 9.0]]
    assert engaged_intervals(t, [False] * 7, end_s=9.0) == []
    assert engaged_intervals([], [], end_s=9.0) == []


def test_lock_gaps_longest_first_and_an_untracked_end():
    t = np.arange(10) / 10.0
    locked = np.array([True, False, True, True, False, False, False, True, False, False])
    assert lock_gaps(t, locked) == [[0.4, 0.3], [0.1, 0.1], [0.8, 0.1]]
    assert lock_gaps(t, locked, most=1) == [[0.4, 0.3]]
    assert lock_gaps(t, np.ones(10, dtype=bool)) == []
    assert lock_gaps(t[:0], locked[:0]) == []


def _trace(**kw) -> RunTrace:
    # Frames at 10 Hz from t = 0 to 1.9; locked from t = 0.5 on, except one lost frame at 1.0.
    frame_t = np.arange(20) / 10.0
    locked = frame_t >= 0.45
    locked[10] = False
    # Four fixes; the first is before the first lock and must be left out.
    base = {
        "scenario": "unit",
        "seed": 3,
        "duration_s": 2.0,
        "fix_t_s": np.array([0.2, 0.5, 0.6, 0.7]),
        "fix_north_m": np.array([9.0, 3.0, 0.0, -1.0]),
        "fix_east_m": np.array([9.0, 4.0, 1.0, 0.0]),
        "truth_fix_north_m": np.zeros(4),
        "truth_fix_east_m": np.zeros(4),
        "fix_cov_ne_m2": np.array([np.eye(2), np.diag([1.0, 4.0]), np.diag([4.0, 1.0]), np.diag([1.0, 1.0])]),
        "frame_t_s": frame_t,
        "frame_locked": locked,
        "latency_ms": np.arange(1.0, 101.0),
        "engaged_t_s": np.array([0.0, 0.5, 1.5]),
        "engaged": np.array([False, True, False]),
    }
    base.update(kw)
    return RunTrace(**base)


def test_report_against_hand_values():
    report = build_report(_trace())
    assert set(report) == TOP_KEYS
    assert report["fixes"] == 3
    assert report["lock_fraction"] == pytest.approx(14.0 / 15.0)  # frames 0.5..1.9, one lost
    assert report["frame_rate_hz"] == pytest.approx(10.0)
    assert report["latency_ms"]["p50"] == pytest.approx(50.5)
    assert report["latency_ms"]["p99"] == pytest.approx(np.percentile(np.arange(1.0, 101.0), 99.0))
    # Errors (3, 4), (0, 1), (-1, 0): radii 5, 1, 1.
    radius = report["error_radius_m"]
    assert radius["mean"] == pytest.approx(7.0 / 3.0)
    assert radius["median"] == 1.0
    assert radius["max"] == 5.0
    assert radius["min"] == 1.0
    assert radius["rmse"] == pytest.approx(math.sqrt(27.0 / 3.0))
    # Offsets are absolute, as in the paper's Table 2.
    assert report["offset_north_m"]["mean"] == pytest.approx(4.0 / 3.0)
    assert report["offset_north_m"]["min"] == 0.0
    assert report["offset_east_m"]["rmse"] == pytest.approx(math.sqrt(17.0 / 3.0))
    # 1-sigma radius sqrt(trace P): sqrt 5, sqrt 5, sqrt 2.
    assert report["predicted_sigma_m"] == pytest.approx((2.0 * math.sqrt(5.0) + math.sqrt(2.0)) / 3.0)
    # NEES: 9/1 + 16/4 = 13; 0 + 1/1 = 1; 1/1 + 0 = 1.
    assert report["nees_mean"] == pytest.approx(5.0)
    # Errors 5, 1, 1 m against 1-sigma radii sqrt(5), sqrt(5), sqrt(2) m.
    assert report["worst_error_over_sigma"] == pytest.approx(5.0 / np.sqrt(5.0))
    assert report["engaged_intervals_s"] == [[0.5, 1.5]]
    assert "servo" not in report
    json.dumps(report, allow_nan=False)


def test_report_with_nothing_locked_is_still_json():
    report = build_report(_trace(frame_locked=np.zeros(20, dtype=bool), latency_ms=np.empty(0)))
    assert report["fixes"] == 0
    assert report["lock_fraction"] == 0.0
    assert report["error_radius_m"]["mean"] is None
    assert report["latency_ms"] == {"p50": None, "p99": None}
    assert report["predicted_sigma_m"] is None
    json.dumps(report, allow_nan=False)
    assert "n/a" in format_report(report)


def test_singular_covariances_are_left_out_of_nees():
    cov = np.array([np.eye(2), np.diag([1.0, 4.0]), np.zeros((2, 2)), np.eye(2)])
    report = build_report(_trace(fix_cov_ne_m2=cov))
    assert report["nees_mean"] == pytest.approx((13.0 + 1.0) / 2.0)


def _second_order_step(zeta: float, wn: float, step: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, 5.0, 1.0 / 30.0)
    wd = wn * math.sqrt(1.0 - zeta**2)
    e = step * np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * t))
    return t, e


def test_servo_step_overshoot_and_settle_of_a_known_response():
    zeta, wn = 0.5, 10.0
    t, e = _second_order_step(zeta, wn)
    result = servo_step_metrics(t + 8.0, e, step_t_s=8.0, tolerance_px=5.0)
    # Overshoot of a second-order system: exp(-pi zeta / sqrt(1 - zeta^2)), 16.3 %.
    assert result.overshoot == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta**2)), rel=0.05)
    assert result.step_px == pytest.approx(100.0)
    # The last sample outside 5 px, plus one frame.
    outside = np.nonzero(np.abs(e) > 5.0)[0][-1]
    assert result.settle_s == pytest.approx(t[outside + 1])
    assert 0.3 < result.settle_s < 1.0


def test_servo_step_in_two_dimensions_and_edge_cases():
    t = np.arange(0.0, 2.0, 0.1)
    decay = np.exp(-3.0 * t)
    e = np.column_stack([60.0 * decay, -80.0 * decay])  # a 100 px step, monotonic
    result = servo_step_metrics(t, e)
    assert result.overshoot == 0.0
    assert result.step_px == pytest.approx(100.0)
    assert result.settle_s == pytest.approx(1.0)  # 100 exp(-3 t) < 5 first after t = 0.9986
    never = servo_step_metrics(t, np.full(t.size, 50.0))
    assert never.settle_s is None
    # The lock must show in the 0.3 s before the step (on the landmark there), not just long before.
    samples_before_the_step_are_ignored = servo_step_metrics(
        np.concatenate([[0.0, 0.75, 0.85, 0.95], t + 1.0]),
        np.concatenate([[500.0, 1.0, -1.0, 0.0], 100.0 * decay]),
        step_t_s=1.0,
    )
    assert samples_before_the_step_are_ignored.measured
    assert samples_before_the_step_are_ignored.step_px == pytest.approx(100.0)


def test_servo_object_in_report():
    t, e = _second_order_step(0.7, 8.0)
    report = build_report(_trace(servo_t_s=t + 1.0, servo_error_px=e, servo_step_t_s=1.0))
    assert set(report["servo"]) == {
        "measured",
        "reason",
        "settle_s",
        "overshoot",
        "step_px",
        "seen_px",
        "hover_px",
        "tolerance_px",
    }
    assert report["servo"]["measured"] is True
    assert report["servo"]["settle_s"] > 0.0
    assert "servo step      settles in" in format_report(report)


def _kicked(zeta: float, wn: float, *, kick_at_s: float = 8.0, step=(100.0, 0.0), noise_px: float = 0.0, seed: int = 0):
    """30 fps detections of a hover: settled at zero, kicked by ``step`` at ``kick_at_s``, a second-order recovery."""
    t = np.arange(kick_at_s - 2.0, kick_at_s + 3.0, 1.0 / 30.0) + 0.01  # exposures not on the kick's instant
    s = np.clip(t - kick_at_s, 0.0, None)
    wd = wn * math.sqrt(1.0 - zeta**2)
    shape = np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * s))
    shape[t < kick_at_s] = 0.0
    e = shape[:, None] * np.asarray(step, dtype=float)[None, :]
    e += np.random.default_rng(seed).normal(0.0, noise_px, e.shape)
    return t, e


def test_servo_step_of_a_kicked_hover_measures_the_kick():
    zeta, wn = 0.6, 20.0
    t, e = _kicked(zeta, wn, step=(60.0, 80.0))
    result = servo_step_metrics(t, e, 8.0, 5.0, step_px=(60.0, 80.0), window_s=2.0)
    assert result.measured, result.reason
    assert result.step_px == pytest.approx(100.0)
    # The first frame after the kick (10 ms in) shows nearly all of it.
    assert result.seen_px == pytest.approx(100.0, rel=0.05)
    assert result.overshoot == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta**2)), rel=0.05)
    mag = np.hypot(e[:, 0], e[:, 1])
    last_outside = np.nonzero(mag > 5.0)[0][-1]
    assert result.settle_s == pytest.approx(t[last_outside + 1] - 8.0)
    assert 0.2 < result.settle_s < 0.5


def test_a_hover_without_a_step_is_no_measurement():
    # What servo-step produced when the kick never reached the gimbal: the hover's few pixels of
    # noise, read as a "step" that settled at once with 100 % overshoot.
    t, e = _kicked(0.6, 20.0, step=(0.0, 0.0), noise_px=1.5, seed=1)
    for kwargs in ({}, {"step_px": (100.0, 0.0), "window_s": 2.0}):
        result = servo_step_metrics(t, e, 8.0, 5.0, **kwargs)
        assert result.settle_s is None
        assert result.overshoot is None
        assert not result.measured
        assert "no step seen" in result.reason
    report = build_report(
        _trace(servo_t_s=t, servo_error_px=e, servo_step_t_s=8.0, servo_step_px=(100.0, 0.0), servo_window_s=2.0)
    )
    assert report["servo"]["measured"] is False
    assert report["servo"]["settle_s"] is None
    assert "no step measured: no step seen" in format_report(report)


def test_a_step_the_other_way_or_a_lost_lock_or_an_unsettled_start_is_no_measurement():
    t, e = _kicked(0.6, 20.0, step=(-100.0, 0.0))
    assert "no step seen" in servo_step_metrics(t, e, 8.0, step_px=(100.0, 0.0)).reason
    t, e = _kicked(0.6, 20.0, step=(100.0, 0.0))
    keep = (t < 8.3) | (t > 8.6)  # 0.3 s without a detection just after the kick
    lost = servo_step_metrics(t[keep], e[keep], 8.0, step_px=(100.0, 0.0), window_s=2.0)
    assert not lost.measured
    assert lost.settle_s is None
    assert "lock lost" in lost.reason
    ends = servo_step_metrics(t[t < 9.0], e[t < 9.0], 8.0, step_px=(100.0, 0.0), window_s=2.0)
    assert "lock lost" in ends.reason  # the detections stop before the window does
    wandering = e.copy()
    wandering[(t > 7.8) & (t < 8.0)] += 30.0
    assert "not on the landmark before the step" in servo_step_metrics(t, wandering, 8.0, step_px=(100.0, 0.0)).reason
    searching = (t < 7.8) | (t >= 8.0)  # the lock came just before the step
    assert "lock lost" in servo_step_metrics(t[searching], e[searching], 8.0, step_px=(100.0, 0.0)).reason


def test_settle_is_judged_in_the_window_and_must_hold():
    t, e = _kicked(0.6, 20.0)
    late = e.copy()
    late[(t > 9.5) & (t < 9.6), 0] = 40.0  # a swing 1.5 s after the kick
    inside = servo_step_metrics(t, late, 8.0, step_px=(100.0, 0.0), window_s=2.0)
    assert inside.settle_s == pytest.approx(9.6 - 8.0, abs=0.04)
    beyond = servo_step_metrics(t, late, 8.0, step_px=(100.0, 0.0), window_s=1.2)
    assert beyond.settle_s == servo_step_metrics(t, e, 8.0, step_px=(100.0, 0.0), window_s=1.2).settle_s < 0.5
    slow = servo_step_metrics(t, np.where(t[:, None] > 8.0, 50.0, 0.0) * [1.0, 0.0], 8.0, step_px=(100.0, 0.0))
    assert slow.measured
    assert slow.settle_s is None  # never back within the tolerance


@settings(max_examples=60, deadline=None)
@given(
    direction_deg=st.floats(-180.0, 180.0),
    step_px=st.floats(30.0, 300.0),
    tau_s=st.floats(0.02, 0.3),
    kick_at_s=st.floats(3.0, 9.0),
)
def test_first_order_recovery_settles_when_the_exponential_says(direction_deg, step_px, tau_s, kick_at_s):
    a = math.radians(direction_deg)
    step = (step_px * math.cos(a), step_px * math.sin(a))
    t = np.arange(kick_at_s - 1.0, kick_at_s + 3.0, 1.0 / 30.0) + 0.005
    s = t - kick_at_s
    e = np.where(s[:, None] >= 0.0, np.exp(-np.clip(s, 0.0, None) / tau_s)[:, None] * step, 0.0)
    result = servo_step_metrics(t, e, kick_at_s, 5.0, step_px=step, window_s=2.5)
    assert result.measured, result.reason
    assert result.overshoot == pytest.approx(0.0, abs=1e-12)
    # Within 5 px once step exp(-s / tau) < 5: the first frame after that instant.
    crossing_s = tau_s * math.log(step_px / 5.0)
    frame_s = 1.0 / 30.0
    assert crossing_s <= result.settle_s <= crossing_s + frame_s + 1e-9


def test_text_is_laid_out_like_table_2_with_the_papers_figures():
    text = format_report(build_report(_trace()))
    rows = ["mean", "median", "75th pct", "25th pct", "max", "min", "RMSE"]
    lines = text.splitlines()
    starts = [next(i for i, line in enumerate(lines) if line.startswith(row)) for row in rows]
    assert starts == sorted(starts)
    header = next(line for line in lines if "north" in line)
    assert "east" in header
    assert "error" in header
    mean_line = lines[starts[0]]
    assert "2.333" in mean_line  # our error radius mean
    assert "0.874" in mean_line  # the paper's field figure
    assert "0.110" in mean_line  # and its simulation figure
    rmse_line = lines[starts[-1]]
    assert "1.079" in rmse_line
    assert "0.121" in rmse_line
    assert "lock fraction" in text
    assert "frame rate" in text
    assert "latency" in text


def test_lock_counts_from_the_servos_first_track_not_a_first_glimpse():
    # Seen once at t = 0.0 while slewing, then not until 0.5; the servo locked (TRACK) at 0.55.
    locked = np.arange(20) / 10.0 >= 0.45
    locked[0] = True
    glimpse = build_report(_trace(frame_locked=locked))
    assert glimpse["first_lock_s"] == pytest.approx(0.0)
    assert glimpse["lock_fraction"] == pytest.approx(16.0 / 20.0)
    tracked = build_report(_trace(frame_locked=locked, first_track_t_s=0.55))
    assert tracked["first_detection_s"] == pytest.approx(0.0)
    assert tracked["first_lock_s"] == pytest.approx(0.55)
    assert tracked["lock_fraction"] == pytest.approx(1.0)  # frames 0.6..1.9 all locked
    assert tracked["fixes"] == 2  # the fix at 0.5 is before the lock


def test_servo_step_reports_the_hovers_own_wander_beside_the_overshoot():
    # A well-damped return (0.2 % overshoot) in a hover that wanders 1 px (1-sigma) either side.
    t, e = _kicked(0.9, 20.0, step=(100.0, 0.0), noise_px=1.0)
    result = servo_step_metrics(t, e, 8.0, 5.0, step_px=(100.0, 0.0), window_s=1.0)
    assert result.measured, result.reason
    before = (t >= 7.7) & (t < 8.0)
    assert result.hover_px == pytest.approx(float(np.max(np.hypot(e[before, 0], e[before, 1]))))
    assert 1.0 < result.hover_px < 5.0
    # The wander reaches the overshoot (past zero against the step), by about the hover's size at most.
    assert result.overshoot < 1.5 * result.hover_px / 100.0
    assert servo_step_metrics(t, e, 8.0, 5.0, step_px=(400.0, 0.0)).hover_px is None  # no step seen

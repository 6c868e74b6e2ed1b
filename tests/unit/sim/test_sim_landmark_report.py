"""report.landmarks: ids used, the jump at a handover, estimate gaps, also when resections alone are fused."""

from __future__ import annotations

import numpy as np
import pytest

from pbvs_companion.estimation.position_filter import Outcome
from pbvs_companion.messages import Detection, Fix
from pbvs_companion.report import RunTrace
from pbvs_companion.sim.landmark_report import landmark_report

_NS = 1_000_000_000


def _fix(t_s: float, landmark_id: int | None) -> tuple[Fix, Outcome]:
    return Fix(round(t_s * _NS), landmark_id, 0.0, 0.0, 0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 1.0)), Outcome.ACCEPTED


def _detection(t_s: float, marker_id: int) -> Detection:
    return Detection(round(t_s * _NS), (0.0, 0.0), (), marker_id, 1.0, "aruco")


def _trace(t_s: np.ndarray, error_m: np.ndarray) -> RunTrace:
    return RunTrace(
        scenario="corridor-pairs",
        seed=1,
        duration_s=20.0,
        fix_t_s=t_s,
        fix_north_m=error_m,
        fix_east_m=np.zeros_like(t_s),
        truth_fix_north_m=np.zeros_like(t_s),
        truth_fix_east_m=np.zeros_like(t_s),
        first_track_t_s=1.0,
    )


def test_resections_alone_date_the_handover_by_the_servo_s_detections_and_gaps_over_1_s_are_counted() -> None:
    # Estimates every 0.1 s from 1 to 5.9 s and 7.5 to 11.9 s (a 1.6 s gap); a 0.3 m jump at 9 s.
    t = np.concatenate([np.arange(1.0, 6.0, 0.1), np.arange(7.5, 12.0, 0.1)])
    error = np.where(t >= 9.0, 0.3, 0.0)
    fixes = [_fix(s, None) for s in t]  # resections: of no one landmark
    detections = [_detection(s, 0) for s in np.arange(1.0, 6.0, 0.1)] + [
        _detection(s, 2) for s in np.arange(9.0, 12.0, 0.1)
    ]
    status = {"landmarks": {"resections": len(fixes), "refused": 0}}
    report = landmark_report(_trace(t, error), fixes, [(round(8.5 * _NS), 0, 2)], status, 0, detections)
    assert report["used"] == [0, 2]
    assert report["resections"] == len(fixes)
    assert report["handover_jump_max_m"] == pytest.approx(0.3, abs=1e-9)
    assert report["gaps_over_1s"] == 1
    assert report["gaps_over_1s_total_s"] == pytest.approx(1.6, abs=0.01)
    assert report["longest_estimate_gap_s"] == pytest.approx(1.6, abs=0.01)


def test_fixes_of_landmarks_date_the_handover_themselves() -> None:
    t = np.arange(1.0, 12.0, 0.1)
    fixes = [_fix(s, 0 if s < 9.0 else 2) for s in t]
    report = landmark_report(_trace(t, np.zeros_like(t)), fixes, [(round(8.5 * _NS), 0, 2)], {}, 0)
    assert report["used"] == [0, 2]
    assert report["handover_jump_max_m"] == pytest.approx(0.0, abs=1e-9)
    assert report["gaps_over_1s"] == 0

"""A 2-simulated-minute soak (tools/soak.py): no task death and no queue growth.

The scenario is tools/soak.py's looped paper-field with its GNSS cycle (degraded from 20 s to
80 s: PBVS engages, releases and engages again), made lighter than paper-field's camera: 640x360
at 10 fps without motion blur. At 1920x1080, 30 fps with blur the 2 simulated minutes took 249 s
of wall time on the 2-core machine, at 640x360 and 15 fps 86 s; this runs in about 60 s.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.virtual_clock]

DURATION_S = 120.0
WARMUP_S = 20.0
SAMPLE_S = 2.0
# How far a queue's depth in the second half may exceed its depth in the first half after the
# warm-up: a bounded queue's momentary fill, not a trend.
SLACK = {
    "tasks": 3,
    "frame_queue": 1,
    "camera_deliveries": 3,
    "joint_history": 10,
    "fc_pending": 3,
    "loop_scheduled": 6,
}


def _soak_module():
    path = Path(__file__).resolve().parents[3] / "tools" / "soak.py"
    spec = importlib.util.spec_from_file_location("pbvs_soak", path)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_two_minute_soak_has_no_task_death_and_no_queue_growth():
    soak = _soak_module()
    scenario = soak.soak_scenario(DURATION_S, width_px=640, height_px=360, frame_rate_hz=10.0)
    out = soak.soak(DURATION_S, warmup_s=WARMUP_S, sample_s=SAMPLE_S, scenario=scenario)
    summary, samples = out["summary"], out["samples"]
    print({k: v for k, v in summary.items() if k not in ("errors", "counters")})
    assert samples[-1]["t_s"] >= DURATION_S - 2 * SAMPLE_S
    assert len(samples) >= 50
    # It flew: fixes throughout, PBVS engaged and released with the GNSS, outputs reached the FC.
    assert summary["fixes"] >= 100
    assert summary["engage_transitions"] >= 2
    assert summary["gps_input_fix3_at_fc"] > 0
    # No task death.
    assert summary["dead_tasks"] == []
    assert all(s["daemon_tasks_dead"] == [] for s in samples)
    assert summary["errors"]["task_restarts"] == 0
    # No queue growth: the second half's deepest is the first half's, within a momentary fill.
    after = [s for s in samples if s["t_s"] >= WARMUP_S]
    mid = (after[0]["t_s"] + after[-1]["t_s"]) / 2.0
    early = [s for s in after if s["t_s"] < mid]
    late = [s for s in after if s["t_s"] >= mid]
    for key, slack in SLACK.items():
        early_max = max(s[key] for s in early)
        late_max = max(s[key] for s in late)
        assert late_max <= early_max + slack, (key, early_max, late_max)
    # The frame queue holds at most 2 by design.
    assert max(s["frame_queue"] for s in after) <= 2

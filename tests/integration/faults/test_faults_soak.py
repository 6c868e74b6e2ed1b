"""A short soak (tools/soak.py): no task death and no queue growth."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration


def _soak_module():
    path = Path(__file__).resolve().parents[3] / "tools" / "soak.py"
    spec = importlib.util.spec_from_file_location("pbvs_soak", path)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_short_soak_has_no_task_death_and_no_queue_growth():
    # 30 simulated s, not 2 min: the 2-core CI machine runs the sim at about real time.
    out = _soak_module().soak(30.0, warmup_s=10.0, sample_s=2.0)
    summary, samples = out["summary"], out["samples"]
    assert len(samples) >= 10
    assert summary["dead_tasks"] == []
    assert summary["errors"]["task_restarts"] == 0
    late = [s for s in samples if s["t_s"] >= 10.0]
    # Bounded queues stay bounded: the frame queue holds at most 2, the delivery set a few.
    assert max(s["frame_queue"] for s in late) <= 2
    assert max(s["camera_deliveries"] for s in late) <= 8
    assert max(s["tasks"] for s in late) - min(s["tasks"] for s in late) <= 8

"""The daemon's LANDING_TARGET through the simulator's FC peer: the pad's place in body FRD, paced, never
stale, never from a frame without the pad (land-on-landmark's hover, the real daemon end to end)."""

from __future__ import annotations

import numpy as np
import pytest

from pbvs_companion import events
from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.sim.runner import SimOptions, run_simulation
from pbvs_companion.sim.scenario import load_scenario, with_overrides

pytestmark = pytest.mark.integration
_NS = 1_000_000_000


def test_the_pad_in_view_is_sent_where_it_is_and_nothing_else(tmp_path):
    scenario = with_overrides(load_scenario("land-on-landmark"), duration_s=10.0, seed=2)
    got: dict = {}
    frames: dict[int, int] = {}  # exposure t_ns -> usable detections

    def on_event(event) -> None:
        if isinstance(event, events.FrameProcessed):
            frames[event.t_ns] = event.usable

    async def started(**kw) -> bool:
        got.update(kw)
        daemon = kw["daemon"]
        daemon._observers = (*daemon._observers, on_event)
        return False

    result = run_simulation(SimOptions(scenario=scenario, work_dir=tmp_path, hooks={"started": started}))
    peer, world, t0 = got["peer"], got["world"], got["t0_ns"]
    received = peer.messages("LANDING_TARGET")
    # A loaded machine holds most as stale (status landing_target.stale): a few are enough here.
    assert len(received) >= 3, result.status["landing_target"]
    assert result.status["landing_target"]["sent"] == len(received)
    arrivals = np.array([r.t_ns for r in received])
    assert np.diff(arrivals).min() >= 0.08 * _NS  # at most rate_hz (10), less the link's jitter
    for r in received:
        m = r.msg
        exposure_ns = m.time_usec * 1000
        assert r.t_ns - exposure_ns <= 0.25 * _NS + 0.02 * _NS  # never older than max_age_ms at the send
        assert frames.get(exposure_ns, 0) >= 1  # a frame in which the pad was detected
        assert m.frame == mavlink2.MAV_FRAME_BODY_FRD
        assert m.position_valid == 1
        los = np.array([-np.tan(m.angle_y), np.tan(m.angle_x), 1.0])  # ArduCopter's angles form
        assert los / np.linalg.norm(los) == pytest.approx(np.array([m.x, m.y, m.z]) / m.distance, abs=1e-5)
        truth = world.vehicle.state((exposure_ns - t0) / _NS, geodetic=False)
        to_pad_body = np.asarray(truth.R_nb).T @ -np.asarray(truth.position_ned_m)
        assert np.hypot(*(np.array([m.x, m.y]) - to_pad_body[:2])) < 0.5  # 10 m up: the fix's error

"""The daemon's LANDING_TARGET through the simulator's FC peer: the pad's place in body FRD for PLND_LAG
before the send, paced, never stale, never without a frame of the pad (land-on-landmark's hover, the
real daemon end to end)."""

from __future__ import annotations

import numpy as np
import pytest

from pbvs_companion import events
from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.sim.runner import SimOptions, run_simulation
from pbvs_companion.sim.scenario import load_scenario, with_overrides

pytestmark = [pytest.mark.integration, pytest.mark.virtual_clock]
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
    # Every one sent arrives, but the last may still be on the loopback when the peer stops.
    assert len(received) <= result.status["landing_target"]["sent"] <= len(received) + 1
    arrivals = np.array([r.t_ns for r in received])
    # At most rate_hz (10): sent at least 90 ms apart; arrivals jitter on a loaded loopback.
    assert np.diff(arrivals).min() >= 0.03 * _NS
    for t in arrivals:
        assert np.count_nonzero((arrivals >= t) & (arrivals < t + _NS)) <= 11
    seen = np.array(sorted(t for t, usable in frames.items() if usable >= 1))  # exposures with the pad
    errors_m = []
    for r in received:
        m = r.msg
        given_ns = m.time_usec * 1000  # the time the vector is for: PLND_LAG (0.1 s) before the send
        assert r.t_ns - given_ns <= 0.1 * _NS + 0.1 * _NS  # plus the loopback hop, slow under load
        # Sent from a frame in which the pad was detected, its exposure at most max_age_ms (0.4 s) ago.
        earlier = seen[seen <= given_ns]
        assert earlier.size, "a target before any frame with the pad"
        assert r.t_ns - earlier[-1] <= 0.4 * _NS + 0.1 * _NS
        assert m.frame == mavlink2.MAV_FRAME_BODY_FRD
        assert m.position_valid == 1
        los = np.array([-np.tan(m.angle_y), np.tan(m.angle_x), 1.0])  # ArduCopter's angles form
        assert los / np.linalg.norm(los) == pytest.approx(np.array([m.x, m.y, m.z]) / m.distance, abs=1e-5)
        truth = world.vehicle.state((given_ns - t0) / _NS, geodetic=False)
        to_pad_body = np.asarray(truth.R_nb).T @ -np.asarray(truth.position_ned_m)
        errors_m.append(float(np.hypot(*(np.array([m.x, m.y]) - to_pad_body[:2]))))
    # 10 m up: the fixes' own error (the simulator's 0.1 m mean, 0.5 m worst under load), not a bias
    print("LANDING_TARGET error vs truth, m: median", np.median(errors_m), "max", max(errors_m))
    assert np.median(errors_m) < 0.25
    assert max(errors_m) < 1.0

"""The FC link drops (the autopilot goes silent) and returns."""

from __future__ import annotations

import pytest
from faults_support import NS, FaultRun, daemon_alive, fast_scenario, run_fault_script

from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.sim.fc_peer import GnssPoint, GnssProfile

pytestmark = pytest.mark.integration

OUTAGE_S = 4.5  # past fc.link_timeout_s (3 s)


def test_fc_link_drops_and_returns(tmp_path):
    events: dict = {}

    async def script(run: FaultRun) -> None:
        daemon, peer, w = run.daemon, run.peer, run.w
        events["peer"] = peer
        await w.wait_for_tracking(fixes=5)
        events["engaged_before"] = daemon.fc.engaged
        events["drop"] = w.now_s()
        peer.pause()
        # While the FC is away its GNSS degrades (HDOP 15): only fresh GPS_RAW_INT may tell.
        peer.set_profile(GnssProfile((GnssPoint(0.0, 3, 15.0, 12.0, 5),)))
        await w.sleep_until(events["drop"] + OUTAGE_S)
        events["engaged_during"] = daemon.fc.engaged
        peer.clear()
        peer.pause(False)
        events["return"] = w.now_s()
        await w.sleep_until(events["return"] + 3.0)
        events["dead_tasks"] = daemon_alive(daemon)
        events["connects"] = daemon.fc.health().connects

    result, w = run_fault_script(tmp_path, script, fast_scenario(jitter=False))
    peer = events["peer"]
    drop, ret = events["drop"], events["return"]
    assert events["engaged_before"] is False
    down = w.first(drop, lambda s: s.status_file.get("fc_link") == "down")
    assert down is not None
    assert 1.5 < down.t_s - drop <= 3.0 + 0.5  # link_timeout_s after the last frame from the FC
    up = w.first(ret, lambda s: s.status_file.get("fc_link") == "up")
    assert up is not None
    assert up.t_s - ret <= 1.5  # the next frame from the FC plus the status poll
    assert events["connects"] == 2
    # Streams re-requested after the return.
    intervals = peer.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)
    requested = {int(r.msg.param1) for r in intervals}
    assert mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT in requested
    assert mavlink2.MAVLINK_MSG_ID_ATTITUDE in requested
    # Engagement re-derived from fresh GPS_RAW_INT: engaged after the first bad report came in.
    first_raw = min(t for t, _ in peer.gps_raw_sent if (t - w.t0_ns) / NS >= ret)
    engaged = w.first(ret, lambda s: s.status["engaged"])
    assert engaged is not None
    if not events["engaged_during"]:
        assert engaged.t_s >= (first_raw - w.t0_ns) / NS
    assert engaged.t_s - ret <= 2.0  # engage_dwell_s 0.5 s after fresh reports
    # The FC was told, and PBVS fixes flow to it again.
    if not events["engaged_during"]:
        texts = [r.msg.text for r in peer.messages("STATUSTEXT")]
        assert any("engag" in t.lower() for t in texts), texts
    assert [r for r in peer.messages("GPS_INPUT") if r.msg.fix_type >= 3]
    assert events["dead_tasks"] == []
    assert result.status["counters"]["task_restarts"] == 0
    # A silent FC is a lost link, not lost GNSS: PBVS must not engage on it (fc/link.py runs the
    # GNSS timeout only while the FC is heard from).
    assert not events["engaged_during"]

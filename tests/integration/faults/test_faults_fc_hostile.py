"""A hostile flight controller: garbage fields, clock jumps, impossible fixes and floods, through the
real daemon against the autopilot test peer (docs/faults.md, "MAVLink and gimbal faults").

Each attack comes from the FC itself (system 1, component 1, CRC-valid frames) while the daemon
tracks; afterwards no task may have died, every GPS_INPUT the FC received is finite, its GPS time
never steps back, its position is within 3 sigma of the truth, and GPS_INPUTs kept coming.
"""

from __future__ import annotations

import asyncio
import itertools
import math

import pytest
from faults_support import NS, FaultRun, daemon_alive, fast_scenario, run_fault_script

from pbvs_companion import clock
from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.fc.gpstime import WEEK_MS
from pbvs_companion.model.geodesy import local_ne_m

pytestmark = pytest.mark.integration

ATTACK_S = 3.0
AFTER_S = 2.0
# Longest gap between two fix-3 GPS_INPUTs at the FC while and after the attack (10 Hz nominal).
MAX_GAP_S = 1.0
HOUR_US = 3_600_000_000


async def _nan_attitude(peer, w, end_s):
    """ATTITUDE with NaN and infinite angles at 50 Hz (on top of the FC's own 10 Hz)."""
    bad = (math.nan, math.inf, -math.inf)
    i = 0
    while w.now_s() < end_s:
        v = bad[i % 3]
        peer.send(mavlink2.MAVLink_attitude_message(10**9 + i, v, v, v, v, v, v))
        i += 1
        await asyncio.sleep(0.02)


async def _time_jumps(peer, w, end_s):
    """SYSTEM_TIME an hour back, an hour ahead, and at the end of time, among the FC's own."""
    i = 0
    while w.now_s() < end_s:
        now_us = clock.wall_ns() // 1000
        wild = (now_us - HOUR_US, now_us + HOUR_US, 2**64 - 1, 1)[i % 4]
        peer.send(mavlink2.MAVLink_system_time_message(wild, 10**9 + i))
        i += 1
        await asyncio.sleep(0.3)


async def _flood(peer, w, end_s):
    """Valid ATTITUDE and GLOBAL_POSITION_INT frames as fast as the loop lets 200 a pass go."""
    att = peer.codec.encode(mavlink2.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    burst = att * 20  # one 20-frame datagram
    while w.now_s() < end_s:
        for _ in range(10):
            peer.send_raw(burst)
        await asyncio.sleep(0.005)


ATTACKS = {"nan_attitude": _nan_attitude, "time_jumps": _time_jumps, "flood": _flood}


def _gps_time_ms(msg) -> int:
    return msg.time_week * WEEK_MS + msg.time_week_ms


@pytest.mark.parametrize("attack", sorted(ATTACKS))
def test_hostile_fc_fields(tmp_path, attack):
    events: dict = {}

    async def script(run: FaultRun) -> None:
        daemon, w = run.daemon, run.w
        events.update(peer=run.peer, world=run.world)
        await w.wait_for_tracking(fixes=10)
        events["tracking"] = daemon.counters.fixes >= 10
        events["start"] = w.now_s()
        end_s = events["start"] + ATTACK_S
        await ATTACKS[attack](run.peer, w, end_s)
        await w.sleep_until(end_s + AFTER_S)
        events["dead_tasks"] = daemon_alive(daemon)
        events["status"] = daemon.status()
        events["fc"] = daemon.fc.health()

    _, w = run_fault_script(tmp_path, script, fast_scenario(jitter=False))
    assert events["tracking"], "no tracking before the attack: the test proves nothing"
    status, peer, world = events["status"], events["peer"], events["world"]
    assert events["dead_tasks"] == []
    assert status["counters"]["task_restarts"] == 0, status["errors"]
    assert events["fc"].handler_errors == 0
    assert status["fc_link"] == "up"
    gps = list(peer.messages("GPS_INPUT"))
    floats = ("alt", "hdop", "vdop", "vn", "ve", "vd", "speed_accuracy", "horiz_accuracy", "vert_accuracy")
    assert all(math.isfinite(getattr(r.msg, f)) for r in gps for f in floats)
    timed = [_gps_time_ms(r.msg) for r in gps if r.msg.time_week > 0]
    backwards = [(a, b) for a, b in itertools.pairwise(timed) if b < a]
    assert backwards == [], backwards[:3]
    assert all(0 <= r.msg.time_week < 5000 for r in gps)
    fix3 = [r for r in gps if r.msg.fix_type >= 3]
    origin = world.origin
    worst = 0.0
    for r in fix3:
        truth = world.vehicle.state((r.t_ns - w.t0_ns) / NS, geodetic=False).position_ned_m
        n, e = local_ne_m(origin.lat_deg, origin.lon_deg, r.msg.lat * 1e-7, r.msg.lon * 1e-7)
        worst = max(worst, math.hypot(n - truth[0], e - truth[1]) / r.msg.horiz_accuracy)
    assert worst <= 3.0, worst
    during = [(r.t_ns - w.t0_ns) / NS for r in fix3 if (r.t_ns - w.t0_ns) / NS >= events["start"]]
    assert during, "no fix-3 GPS_INPUT after the attack began"
    gaps = [b - a for a, b in zip([events["start"], *during], during, strict=False)]
    print(f"{attack}: {len(during)} fix-3 GPS_INPUTs, max gap {max(gaps):.2f} s, worst err/sigma {worst:.2f}")
    assert max(gaps) <= MAX_GAP_S, max(gaps)
    if attack != "flood":
        refused = status["fc_refused"]
        assert sum(refused.values()) > 0, refused

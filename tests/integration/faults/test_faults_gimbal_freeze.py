"""The gimbal stream freezes (1-10 s) and comes back, or its MCU clock runs backwards, through the
real daemon (docs/faults.md, "MAVLink and gimbal faults").

A freeze: no fix may go out while the gimbal's samples are stale, and after the stream returns no
fix-3 GPS_INPUT may be off by more than MAX_SIGMA_RATIO times the accuracy it claims (scored
against the truth at the instant its GPS time names). Before the attitude re-acquired after a
gap, a 5 s freeze gave fixes 3.4-3.8 m off that claimed 0.09-0.39 m (ratio 39). A 1 s freeze
(its samples arrive late in one burst) left the event loop 40 ms late once, and the simulated
camera then rendered the gimbal's pose 40 ms past the exposure (ratio 17) until the emulator kept
the plant's past states. Without any fault this scenario's fix-3 GPS_INPUTs reach 1.6-2.4 over
seeds 1-5 (2.6-4.7 before the AHRS's tilt sigma carried its start-up; tools/gimbal_freeze.py
--freeze 0.01).
Backwards timestamps: the link is not up, and no fix goes out.
"""

from __future__ import annotations

import asyncio

import pytest
from faults_support import NS, FaultRun, daemon_alive, fast_scenario, gps_input_errors_m, run_fault_script

from pbvs_companion import clock

pytestmark = pytest.mark.integration

AFTER_S = 8.0
# Fix-3 GPS_INPUTs later than this after the freeze began would be backed by stale samples: the
# fix age limit (max_fix_age_ms 250) plus the transport slack of faults_support.
STALE_AFTER_S = 0.35
MAX_SIGMA_RATIO = 3.0


def _run(tmp_path, script) -> dict:
    events: dict = {}

    async def steady_then_script(run: FaultRun) -> None:
        daemon, w = run.daemon, run.w
        events.update(w=w, peer=run.peer, world=run.world, t0_ns=run.t0_ns)
        events["wall_minus_monotonic_ns"] = clock.wall_ns() - clock.monotonic_ns()
        await w.wait_for_tracking(fixes=15)
        events["tracking"] = daemon.counters.fixes >= 15
        await asyncio.sleep(3.0)  # steady tracking: the AHRS past its first acquisition
        await script(daemon, run.emulator, w, events)
        events["dead_tasks"] = daemon_alive(daemon)
        events["status"] = daemon.status()

    run_fault_script(tmp_path, steady_then_script, fast_scenario(world_s=50.0, jitter=False))
    assert events["tracking"], "no tracking before the fault: the test proves nothing"
    assert events["dead_tasks"] == []
    assert events["status"]["counters"]["task_restarts"] == 0
    return events


@pytest.mark.parametrize("freeze_s", [1.0, 5.0, 10.0])
def test_gimbal_freeze_and_return(tmp_path, freeze_s):
    async def script(daemon, emulator, w, events):
        events["freeze"] = w.now_s()
        emulator.freeze(freeze_s, "stop")
        await w.sleep_until(events["freeze"] + freeze_s)
        events["resume"] = w.now_s()
        await w.sleep_until(events["resume"] + AFTER_S)

    events = _run(tmp_path, script)
    w, f0, r0 = events["w"], events["freeze"], events["resume"]
    gps = [r for r in events["peer"].messages("GPS_INPUT") if r.msg.fix_type >= 3]
    stale = [(r.t_ns - w.t0_ns) / NS for r in gps if f0 + STALE_AFTER_S < (r.t_ns - w.t0_ns) / NS < r0]
    assert stale == [], f"fix-3 GPS_INPUTs sent while the gimbal was frozen: {stale[:5]}"
    scored = gps_input_errors_m(events["peer"], events["world"], events["t0_ns"], events["wall_minus_monotonic_ns"])
    after = [(t, err, sigma) for t, err, sigma in scored if t >= r0]
    assert after, "no fix-3 GPS_INPUT after the gimbal came back"
    worst = max(after, key=lambda f: f[1] / f[2])
    print(f"freeze {freeze_s:g} s: {len(after)} fixes after, worst {worst[1]:.2f} m claimed {worst[2]:.2f} m")
    assert worst[1] / worst[2] <= MAX_SIGMA_RATIO, worst
    # Tracking resumes: fixes reach the FC again within the AHRS's re-acquisition and a few frames.
    assert after[0][0] - r0 <= 5.0, after[0][0] - r0


def test_gimbal_clock_running_backwards_is_not_up(tmp_path):
    async def script(daemon, emulator, w, events):
        core = emulator.core
        events["fault"] = w.now_s()
        core.clock_fault(clock.monotonic_ns(), rate=-1.0)  # every stamp older than the last
        await w.sleep_until(events["fault"] + 4.0)
        events["fixes_during"] = daemon.counters.fixes
        await asyncio.sleep(0)

    events = _run(tmp_path, script)
    w, t_fault = events["w"], events["fault"]
    late = [s for s in w.samples if s.t_s > t_fault + 1.0]
    assert late
    assert all(s.status["gimbal_link"] != "up" for s in late), [s.status["gimbal_link"] for s in late][:10]
    gps = [r for r in events["peer"].messages("GPS_INPUT") if r.msg.fix_type >= 3]
    assert [r for r in gps if (r.t_ns - w.t0_ns) / NS > t_fault + STALE_AFTER_S + 0.5] == []

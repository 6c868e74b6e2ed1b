"""Gimbal emulator killed mid-flight and restarted 3 s later, through the real daemon."""

from __future__ import annotations

import numpy as np
import pytest
from faults_support import (
    NS,
    FaultRun,
    daemon_alive,
    fast_scenario,
    fix_times_ns,
    run_fault_script,
    unbacked_gps_inputs,
)

pytestmark = pytest.mark.integration

OUTAGE_S = 3.0
AFTER_S = 6.0
DOWN_DEADLINE_S = 0.5
# The rebooted gimbal's attitude is re-acquired from scratch (imufusion's 3 s start-up, see
# AhrsEstimator._reacquire) before any fix: 2 s was met only by coasting on the attitude from
# before the outage, which after a 5 s freeze put fixes 3.8 m off (docs/faults.md).
RESUME_DEADLINE_S = 4.5


class _Shifted:
    """The world's body truth and disturbances seen by a rebooted emulator core (its clock restarts).

    The simulator's camera asks the core for joint jitter on the world's clock, the core's own
    sensors on its own: so this scenario runs without stabilisation jitter.
    """

    def __init__(self, world, offset_s: float) -> None:
        self._world = world
        self._offset_s = offset_s

    def body_state(self, t_s):
        return self._world.body_state(t_s + self._offset_s)

    def accel_m_s2(self, t_s):
        return self._world.accel_m_s2(t_s + self._offset_s)

    def baro_height_m(self, t_s):
        return self._world.baro_height_m(t_s + self._offset_s)


def test_gimbal_killed_and_restarted(tmp_path):
    events: dict[str, float] = {}

    async def script(run: FaultRun) -> None:
        daemon, emulator, w = run.daemon, run.emulator, run.w
        events["peer"] = run.peer
        # The aircraft's udev symlink (/dev/gimbal): the daemon opens the name, not /dev/pts/N.
        link = tmp_path / "gimbal"
        link.symlink_to(emulator.endpoint)
        daemon.gimbal.config = daemon.gimbal.config.model_copy(update={"serial_url": str(link)})
        await w.wait_for_tracking()
        events["fixes_before"] = daemon.counters.fixes
        events["kill"] = w.now_s()
        await emulator.stop()  # the device vanishes: the host's port hangs up
        link.unlink()
        await w.sleep_until(events["kill"] + OUTAGE_S)
        events["fixes_during"] = daemon.counters.fixes
        await emulator.start()
        core = emulator.core
        # The rebooted MCU's clock starts again; the simulated world's does not.
        shifted = _Shifted(run.world, (core.host_ns_of_mcu(core.config.mcu_clock_start_us) - run.t0_ns) / NS)
        core.truth, core.disturbance = shifted, shifted
        link.symlink_to(emulator.endpoint)
        events["return"] = w.now_s()
        await w.sleep_until(events["return"] + AFTER_S)
        events["dead_tasks"] = daemon_alive(daemon)

    record = tmp_path / "run.pbvsrec"
    result, w = run_fault_script(tmp_path, script, fast_scenario(jitter=False), record)
    assert events["fixes_before"] > 5, "no tracking before the fault: the test proves nothing"
    kill, ret = events["kill"], events["return"]

    # Down in the status (the daemon's and the file's) within 0.5 s.
    down = w.first(kill, lambda s: s.status["gimbal_link"] == "down")
    assert down is not None
    assert down.t_s - kill <= DOWN_DEADLINE_S, down
    down_file = w.first(kill, lambda s: s.status_file.get("gimbal_link") == "down")
    assert down_file is not None
    assert down_file.t_s - kill <= DOWN_DEADLINE_S, down_file
    assert all(s.status["gimbal_link"] == "down" for s in w.samples if kill + DOWN_DEADLINE_S <= s.t_s < ret)

    # No fix while the gimbal is away, and no fix-3 GPS_INPUT that a fresh fix does not back.
    fixes = fix_times_ns(record)
    fix_s = [(t - w.t0_ns) / NS for t in fixes]
    max_age_ms = 250.0
    # (a frame exposed just after the last IMU sample may still be fixed from the attitude history)
    assert [t for t in fix_s if kill + 0.1 < t < ret] == []
    # The peer is the FC: what it received is what counts.
    assert not unbacked_gps_inputs(events["peer"], fixes, max_age_ms)
    late = [
        r
        for r in events["peer"].messages("GPS_INPUT")
        if r.msg.fix_type >= 3 and kill + max_age_ms / 1000 + 0.05 < (r.t_ns - w.t0_ns) / NS < ret
    ]
    assert late == []

    # Back up, and tracking (a fix sent to the filter) within 2 s of the link's return.
    up = w.first(ret, lambda s: s.status["gimbal_link"] == "up")
    assert up is not None, "the gimbal link never came back"
    resumed = [t for t in fix_s if t > ret]
    assert resumed, "no fix after the gimbal came back"
    print(f"first fix {resumed[0] - ret:.2f} s after the gimbal came back")
    assert resumed[0] - ret <= RESUME_DEADLINE_S, resumed[0] - ret
    assert np.count_nonzero(np.array(resumed) < ret + AFTER_S) > 5
    assert events["dead_tasks"] == []
    assert result.status["counters"]["task_restarts"] == 0
    assert result.status["gimbal_link"] == "up"

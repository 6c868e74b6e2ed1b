"""10% of the bytes corrupted on the gimbal and FC links: counted, the links stay up, no wrong fix."""

from __future__ import annotations

import os

import numpy as np
import pytest
from corrupting_relay import PtyRelay, UdpRelay
from faults_support import Watcher, daemon_alive, fast_scenario, gps_input_errors_m, script_in_world

from pbvs_companion.sim.runner import SimOptions, run_simulation

pytestmark = pytest.mark.integration

RATE = float(os.environ.get("PBVS_CORRUPT_RATE", "0.1"))
RUN_S = 20.0
# Measured max horizontal error of a fix-3 GPS_INPUT on this run without corruption is ~0.5 m
# (hover 10 m from a 1 m marker); 1 m is the bound a corrupted sample that passed a CRC must not
# push a fix beyond.
MAX_ERROR_M = 1.0
# Mean corruption burst in bytes: 1 = independent bytes. Override to measure other figures.
BURST_BYTES = float(os.environ.get("PBVS_CORRUPT_BURST_BYTES", "1"))


def test_corrupted_bytes_on_gimbal_and_fc_links(tmp_path):
    events: dict = {}

    async def endpoints(*, gimbal_url, fc_endpoint):
        gimbal = PtyRelay(gimbal_url, rate=RATE, seed=11, burst_bytes=BURST_BYTES)
        fc = UdpRelay(int(fc_endpoint.rsplit(":", 1)[1]), rate=RATE, seed=12, burst_bytes=BURST_BYTES)
        events["relays"] = (gimbal, fc)
        return await gimbal.start(), f"udpout:127.0.0.1:{await fc.start()}"

    async def started(*, daemon, emulator, peer, camera, t0_ns, world):
        del emulator, camera
        events.update(peer=peer, world=world)
        w = Watcher(daemon, t0_ns, tmp_path / "status.json")
        events["w"] = w
        w.start()
        try:
            await w.wait_for_tracking(fixes=5, timeout_s=20.0)
            events["t_tracking"] = w.now_s()
            events["fixes_at_tracking"] = daemon.counters.fixes
            await w.sleep_until(events["t_tracking"] + RUN_S)
            events["fixes_end"] = daemon.counters.fixes
            events["status"] = daemon.status()
            events["dead_tasks"] = daemon_alive(daemon)
        finally:
            await w.stop()
            for relay in events["relays"]:
                await relay.stop()
        return True

    scenario = fast_scenario(jitter=False)
    run_simulation(SimOptions(scenario=scenario, work_dir=tmp_path, hooks={"endpoints": endpoints, "started": started}))
    w: Watcher = events["w"]
    assert script_in_world(w, scenario)
    gimbal, fc = events["relays"]
    for counters in (gimbal.counters.to_host, gimbal.counters.to_device, fc.counters.to_host, fc.counters.to_device):
        print(f"relay: {counters.bytes_in} bytes, {counters.corrupted} corrupted")
        assert counters.bytes_in > 500
        assert abs(counters.corrupted / counters.bytes_in - RATE) < 0.03
    status = events["status"]
    errors = status["errors"]
    # Counted: the decoders saw the garbage.
    assert errors["gimbal_crc"] + errors["gimbal_bad_frames"] > 0, errors
    assert errors["fc_bad_bytes"] > 0, errors
    # The links stayed up from the first fix on.
    t0 = events["t_tracking"]
    window = [s for s in w.samples if t0 <= s.t_s]
    down = {key: [round(s.t_s, 2) for s in window if s.status[key] != "up"] for key in ("gimbal_link", "fc_link")}
    print(f"errors {errors}; down samples {down}; fixes {events['fixes_end'] - events['fixes_at_tracking']}")
    assert down == {"gimbal_link": [], "fc_link": []}, down
    # Fixes continued: at least a fix a second on average (15 fps frames, one landmark).
    assert events["fixes_end"] - events["fixes_at_tracking"] >= RUN_S, events
    assert events["dead_tasks"] == []
    assert status["counters"]["task_restarts"] == 0
    # No wrong fix reached the FC.
    errs = gps_input_errors_m(events["peer"], events["world"], w.t0_ns)
    assert errs, "no fix-3 GPS_INPUT reached the peer"
    worst = max(e[1] for e in errs)
    print(f"GPS_INPUT fix-3: {len(errs)}, max error {worst:.3f} m, p50 {np.median([e[1] for e in errs]):.3f} m")
    assert worst <= MAX_ERROR_M, worst

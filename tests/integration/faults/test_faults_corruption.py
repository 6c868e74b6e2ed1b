"""10% of the bytes corrupted on the gimbal and FC links: counted, the links stay up, no wrong fix.

"10% of traffic" is modelled two ways (corrupting_relay.py), both with 10% of the bytes hit:

* ``bursts`` (mean 32 bytes, about one frame: a motor's interference, a fading radio): about
  20-30% of the frames are lost. Asserted in full: counted, both links up throughout, a fix a
  second at least and fix-3 GPS_INPUTs reaching the FC, none of them wrong.
* ``independent`` bytes: a bit error rate of about 1.3%. A MAVLink frame survives with
  p = 0.9^n (n = 21..73 bytes: 11% .. 0.05%) and a lost length byte takes the next frame with it,
  so the FC delivers ~0.2 valid frames/s (its heartbeat unseen for 40 s: the link never locks)
  and the gimbal 0-2 of its 200 IMU samples/s: no liveness rule can call such a link up, and
  nothing can be tracked. Counted, no task dies and no wrong
  fix goes out; the links-up/fixes part is an expected failure with the measured figures.
"""

from __future__ import annotations

import math
import os

import pytest
from corrupting_relay import PtyRelay, UdpRelay
from faults_support import FaultRun, daemon_alive, fast_scenario, gps_input_errors_m, run_fault_script

from pbvs_companion import clock
from pbvs_companion.model.geodesy import local_ne_m

pytestmark = pytest.mark.integration

RATE = float(os.environ.get("PBVS_CORRUPT_RATE", "0.1"))
RUN_S = 20.0
# Max horizontal error vs truth of the daemon's healthy estimates (and of the fix-3 GPS_INPUTs the
# FC received) on this run without corruption: 0.47 m (0.49 m), hover 10 m from a 1 m marker;
# with 10% in 32-byte bursts 0.52 m (0.53 m). 1 m (2x the uncorrupted max) is the bound a
# corrupted sample that passed a CRC must not push a fix beyond.
MAX_ERROR_M = 1.0


def _estimate_errors_m(estimates, world, from_s: float) -> list[float]:
    """Horizontal distance from the truth of each healthy estimate from ``from_s`` on."""
    origin, out = world.origin, []
    for t_s, est in estimates:
        if t_s < from_s or not est.healthy:
            continue
        truth = world.vehicle.state(t_s, geodetic=False).position_ned_m
        n, e = local_ne_m(origin.lat_deg, origin.lon_deg, est.lat_deg, est.lon_deg)
        out.append(math.hypot(n - truth[0], e - truth[1]))
    return out


def _assert_corrupted_at_rate(relays, burst_bytes: float) -> None:
    """Each direction of both relays carried traffic and corrupted RATE of it."""
    gimbal, fc = relays
    for counters in (gimbal.counters.to_host, gimbal.counters.to_device, fc.counters.to_host, fc.counters.to_device):
        print(f"relay: {counters.bytes_in} bytes, {counters.corrupted} corrupted")
        assert counters.bytes_in > 300
        # 4 sigma of the realised fraction; bursts of mean b make it (2b - 1)x as variable.
        n = counters.bytes_in
        tolerance = 4.0 * math.sqrt(RATE * (1.0 - RATE) * (2.0 * burst_bytes - 1.0) / n) + 0.005
        assert abs(counters.corrupted / n - RATE) < tolerance, (counters, tolerance)


@pytest.mark.parametrize("burst_bytes", [32.0, 1.0], ids=["bursts", "independent"])
def test_corrupted_bytes_on_gimbal_and_fc_links(tmp_path, burst_bytes):
    events: dict = {}
    bursts = burst_bytes > 1.0
    # Nothing is tracked through independent corruption: a shorter run measures the same.
    run_s, acquire_s = (RUN_S, 20.0) if bursts else (8.0, 8.0)

    async def endpoints(*, gimbal_url, fc_endpoint):
        gimbal = PtyRelay(gimbal_url, rate=RATE, seed=11, burst_bytes=burst_bytes)
        fc = UdpRelay(int(fc_endpoint.rsplit(":", 1)[1]), rate=RATE, seed=12, burst_bytes=burst_bytes)
        events["relays"] = (gimbal, fc)
        return await gimbal.start(), f"udpout:127.0.0.1:{await fc.start()}"

    async def script(run: FaultRun) -> None:
        daemon, w = run.daemon, run.w
        events.update(peer=run.peer, world=run.world, wall_minus_monotonic_ns=clock.wall_ns() - clock.monotonic_ns())
        fc_frames = []  # arrival of each valid frame from the locked autopilot
        daemon.fc.on_message(lambda msg, t_ns: fc_frames.append(t_ns))
        events["fc_frames"] = fc_frames
        try:
            await w.wait_for_tracking(fixes=5, timeout_s=acquire_s)
            events["t_tracking"] = w.now_s()
            events["fixes_at_tracking"] = daemon.counters.fixes
            await w.sleep_until(events["t_tracking"] + run_s)
            events["fixes_end"] = daemon.counters.fixes
            events["status"] = daemon.status()
            events["dead_tasks"] = daemon_alive(daemon)
            events["imu_rate_hz"] = daemon.gimbal.health().imu_rate_hz
            events["estimates"] = list(daemon._observers[0].estimates)  # the simulator's collector
        finally:
            for relay in events["relays"]:
                await relay.stop()

    _, w = run_fault_script(tmp_path, script, fast_scenario(jitter=False), hooks={"endpoints": endpoints})
    _assert_corrupted_at_rate(events["relays"], burst_bytes)
    status = events["status"]
    errors = status["errors"]
    # Counted: the decoders saw the garbage.
    assert errors["gimbal_crc"] + errors["gimbal_bad_frames"] > 0, errors
    assert errors["fc_bad_bytes"] > 0, errors
    assert events["dead_tasks"] == []
    assert status["counters"]["task_restarts"] == 0
    # No wrong fix: neither a healthy estimate of the daemon nor a fix-3 GPS_INPUT the FC received.
    est_errs = _estimate_errors_m(events["estimates"], events["world"], events["t_tracking"])
    errs = gps_input_errors_m(events["peer"], events["world"], w.t0_ns, events["wall_minus_monotonic_ns"])
    worst_est = max(est_errs, default=0.0)
    worst = max((e[1] for e in errs), default=0.0)
    print(
        f"healthy estimates: {len(est_errs)}, max error {worst_est:.3f} m; GPS_INPUT fix-3: {len(errs)}, max error {worst:.3f} m"
    )
    assert worst_est <= MAX_ERROR_M, worst_est
    assert worst <= MAX_ERROR_M, worst
    # The links stayed up from the first fix on, and fixes continued (a fix a second at least,
    # and a fix-3 GPS_INPUT a second at the FC).
    t0 = events["t_tracking"]
    window = [s for s in w.samples if t0 <= s.t_s]
    down = {key: sum(s.status[key] != "up" for s in window) * w.period_s for key in ("gimbal_link", "fc_link")}
    fixes = events["fixes_end"] - events["fixes_at_tracking"]
    figures = (
        f"down for {down} s of {run_s} s; fixes {fixes}; FC valid frames {len(events['fc_frames']) / w.now_s():.2f}/s; "
        f"gimbal IMU {events['imu_rate_hz']:.0f} Hz"
    )
    print(f"errors {errors}; {figures}")
    missed = []
    if any(down.values()):
        missed.append(f"links down for {down} s")
    if fixes < run_s or len(errs) < run_s:
        missed.append(f"{fixes} fixes in {run_s} s, {len(errs)} fix-3 GPS_INPUTs")
    if missed and not bursts:
        # Measured: no autopilot heartbeat in the run (the link never locks; ~0.2 valid stream
        # frames/s), the gimbal IMU at 0-2 of 200 Hz; no fix. See the module docstring.
        pytest.xfail("; ".join(missed) + f" ({figures})")
    assert not missed, figures

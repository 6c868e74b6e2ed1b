"""``sim --fc-endpoint EP --truth-from-fc`` through the autopilot test peer on loopback (real time)."""

from __future__ import annotations

import asyncio
import contextlib
import math

import numpy as np
import pytest

from pbvs_companion import clock
from pbvs_companion.cli import main
from pbvs_companion.model.atmosphere import GRAVITY_M_S2
from pbvs_companion.sim.fc_peer import AutopilotPeer
from pbvs_companion.sim.runner import SimOptions, simulate
from pbvs_companion.sim.scenario import load_scenario, with_overrides
from pbvs_companion.sim.vehicle import VehicleTruth

# The peer flies the scenario's route shifted by this much: the run must follow the peer.
SHIFT_NORTH_M = 1.5
SHIFT_EAST_M = -1.0
DURATION_S = 10.0  # real time: the attitude needs ~3 s from the first IMU sample (imufusion start-up)
# As SITL does, the peer's vehicle stands on the ground at first, then it is at the route's start.
GROUND_S = 2.0


def _shifted(scenario):
    route = scenario.route.model_copy(
        update={
            "start_north_m": scenario.route.start_north_m + SHIFT_NORTH_M,
            "start_east_m": scenario.route.start_east_m + SHIFT_EAST_M,
        }
    )
    return scenario.model_copy(update={"route": route})


async def _fly(peer: AutopilotPeer, truth: VehicleTruth) -> None:
    """The peer's own 'physics': its truth follows a scripted vehicle in real time, at 50 Hz."""
    t0 = clock.monotonic_ns()
    ground_alt_m = truth.scenario.origin.alt_m
    while True:
        t_s = (clock.monotonic_ns() - t0) / 1e9
        v = truth.state(max(0.0, t_s - GROUND_S))
        alt_m = v.alt_m if t_s >= GROUND_S else ground_alt_m
        peer.set_truth(v.lat_deg, v.lon_deg, alt_m, v.velocity_ned_m_s)
        peer.set_attitude(v.roll_rad, v.pitch_rad, v.yaw_rad)
        force_b = v.R_nb.T @ (np.asarray(v.accel_ned_m_s2) - np.array([0.0, 0.0, GRAVITY_M_S2]))
        peer.set_body_motion(v.body_rate_rad_s, tuple(float(x) for x in force_b))
        await asyncio.sleep(0.02)


async def _run_against_peer(scenario, work_dir):
    peer = AutopilotPeer(listen="udp:127.0.0.1:0", autopilot="ardupilot")
    flown = _shifted(scenario)
    await peer.start()
    flyer = asyncio.create_task(_fly(peer, VehicleTruth(flown)), name="test-peer-flyer")
    try:
        result = await simulate(
            SimOptions(
                scenario=scenario,
                fc_endpoint=f"udpout:127.0.0.1:{peer.port}",
                truth_from_fc=True,
                work_dir=work_dir,
            )
        )
    finally:
        flyer.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await flyer
        await peer.stop()
    return result, peer, flown


async def test_truth_comes_from_the_peers_simstate(tmp_path):
    scenario = with_overrides(load_scenario("paper-sim"), duration_s=DURATION_S, seed=1)
    result, peer, flown = await _run_against_peer(scenario, tmp_path)
    report, trace = result.report, result.trace

    # The daemon's FC link asked the peer for the SITL truth streams, and they arrived.
    assert peer.intervals_us.get(164, 0) > 0, peer.intervals_us
    fc_truth = report["fc_truth"]
    assert fc_truth["simstate"] > 3 * DURATION_S, fc_truth
    assert fc_truth["first_sample_s"] is not None, fc_truth
    assert fc_truth["first_sample_s"] < 4.0, fc_truth
    assert fc_truth["altitude_source"] == "sim_state", fc_truth

    # The truth in the report is the peer's vehicle (the shifted start), not the scenario's route.
    late = trace.truth_t_s > GROUND_S + 1.0
    north = float(np.mean(trace.truth_north_m[late]))
    east = float(np.mean(trace.truth_east_m[late]))
    assert north == pytest.approx(flown.route.start_north_m, abs=0.3)
    assert east == pytest.approx(flown.route.start_east_m, abs=0.3)
    assert abs(north - scenario.route.start_north_m) > 1.0

    # The camera was rendered from that truth too: the fixes agree with it.
    print({k: report[k] for k in ("fixes", "lock_fraction", "error_radius_m", "fc_truth")})  # shown with -rP
    assert report["fixes"] > 5, report["fixes"]
    radius = report["error_radius_m"]
    assert math.isfinite(radius["median"])
    assert radius["median"] < 0.5, radius  # sane, not the accuracy target (that is the benchmark's)
    assert float(np.median(trace.fix_north_m)) == pytest.approx(north, abs=0.5)


def test_truth_from_fc_without_fc_endpoint_is_a_usage_error(capsys):
    code = main(["sim", "--scenario", "paper-sim", "--duration", "1", "--truth-from-fc", "--quiet"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "--truth-from-fc" in err[0]
    assert "--fc-endpoint" in err[0]

"""``sim --gimbal siyi|mavlink``: a few simulated seconds through the real daemon, its joints_fc attitude."""

from __future__ import annotations

import math

import pytest

from pbvs_companion.estimation.fc_attitude import FcAttitudeEstimator
from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.sim.runner import SimOptions, run_simulation
from pbvs_companion.sim.scenario import load_scenario, parse_scenario

pytestmark = [pytest.mark.integration, pytest.mark.virtual_clock]


def _cheap(backend: str, duration_s: float = 8.0):
    """gnss-dropout (a 1 m ArUco, hovering 10 m away) at 640x360, 15 fps, no blur: cheap to render."""
    data = load_scenario("gnss-dropout").model_dump()
    data.update(duration_s=duration_s, seed=3)
    data["camera"].update(width_px=640, height_px=360, frame_rate_hz=15.0, motion_blur=False)
    data["gimbal"]["backend"] = backend
    return parse_scenario(data)


@pytest.mark.parametrize("backend", ["siyi", "mavlink"])
def test_an_off_the_shelf_gimbal_positions_the_aircraft_through_the_real_daemon(backend, tmp_path):
    seen = {}

    async def started(*, daemon, peer, emulator, **_):
        seen["daemon"], seen["peer"], seen["emulator"] = daemon, peer, emulator
        return False

    result = run_simulation(SimOptions(scenario=_cheap(backend), work_dir=tmp_path, hooks={"started": started}))
    daemon, peer = seen["daemon"], seen["peer"]
    assert daemon.config.gimbal.backend == backend
    assert daemon.config.estimation.attitude.mode == "joints_fc"  # the default without a gimbal IMU
    attitude = daemon.attitude
    assert isinstance(attitude, FcAttitudeEstimator)
    assert attitude.composed > 100  # gimbal samples composed with the FC's attitude
    # The FC was asked for its quaternion at 50 Hz and its barometer at 10 Hz.
    assert peer.intervals_us[mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION] <= 20_000
    assert peer.intervals_us[mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE] <= 100_000
    report = result.report
    assert report["fixes"] > 50
    assert report["lock_fraction"] > 0.9
    # Sane, not a target (those are measured by `sim` itself): the FC's heading error at 10 m.
    assert report["error_radius_m"]["median"] < 1.0
    assert math.isfinite(report["predicted_sigma_m"])
    status = result.status
    assert status["gimbal_link"] == "up"
    assert status["counters"]["no_attitude"] == 0
    assert status["counters"]["no_height"] < report["fixes"] // 2  # the FC's barometer gives the height
    if backend == "mavlink":
        # The daemon's stop gave primary control back to the FC's gimbal manager before its FC
        # link closed (the release goes through that link).
        manager = seen["emulator"].manager
        assert manager.primary == (0, 0)

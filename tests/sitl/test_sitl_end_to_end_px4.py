"""PX4 SITL with SIH (marker ``sitl``): the user's whole chain, from arming on the ground to GNSS loss and back.

Skipped unless PX4_SITL names a ``px4_sitl_sihlocal`` build's ``bin/px4`` (docs/sitl.md). Each test
runs tools/sitl/fly_e2e_px4.py inside ``unshare -rn``: the shipped PX4 parameter file for the mode
loaded *whole* (PARAM_SET per line, then a restart), the daemon through ``pbvs-companion sim
--realtime --fc-endpoint udpin:127.0.0.1:14540 --truth-from-fc`` (PX4's ground truth,
HIL_STATE_QUATERNION), arm on the ground with the arming checks at their defaults, take off,
``failure gps off`` for 60 s near the landmark, ``failure gps ok``. About 4 min per mode.
"""

from __future__ import annotations

import pytest
from sitl_support import PX4_BINARY, REPO, assert_gnss_outage_targets, run_in_netns, skip_without_sitl

pytestmark = pytest.mark.sitl


@skip_without_sitl(px4=True)
@pytest.mark.parametrize("mode", ["vision_position", "global_position_sensor"])
def test_px4_arm_on_the_ground_lose_gnss_in_flight_and_get_it_back(mode):
    r, text, returncode = run_in_netns(REPO / "tools/sitl/fly_e2e_px4.py", "--binary", PX4_BINARY, "--mode", mode)
    assert "error" not in r, text
    # every line of the shipped file exists in this firmware and reads back as written, with the
    # file's type; only the [wiring] serial-port lines may be absent (a posix SITL has no TELEM2)
    assert r["params_checked"] >= 10, text
    assert r["params_missing"] == [], text
    assert set(r["params_absent_wiring"]) <= {"MAV_1_CONFIG", "SER_TEL2_BAUD"}, text
    assert r["params_differ"] == {}, text
    assert r["params_type_differ"] == {}, text
    # arming on the ground, GNSS good, at the first attempt once EKF2 is on GNSS, checks at defaults
    assert r["armed_after_s"] < 10.0, text
    assert not r["prearm_texts"], text
    # 60 s without GNSS near the landmark, then GNSS back (EKF2 takes it by itself): the mode kept, armed
    assert_gnss_outage_targets(r, text)
    assert r["mode_kept_armed"], text
    assert r["ok"], text
    assert returncode == 0, text

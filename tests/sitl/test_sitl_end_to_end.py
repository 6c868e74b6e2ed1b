"""ArduCopter SITL (marker ``sitl``): the user's whole chain, from arming on the ground to GNSS loss and back.

Skipped unless ARDUPILOT_SITL names a binary (docs/sitl.md). Each test runs tools/sitl/fly_e2e.py
inside ``unshare -rn``: SITL loaded with the shipped parameter file for the mode *whole*, the
daemon through ``pbvs-companion sim --realtime --fc-endpoint tcp:127.0.0.1:5762 --truth-from-fc``,
GUIDED, arm on the ground with the arming checks at their defaults, take off, GNSS off in SITL
(SIM_GPS1_ENABLE 0) for 60 s near the landmark, GNSS back. About 4 min per mode.
"""

from __future__ import annotations

import pytest
from sitl_support import BINARY, REPO, assert_gnss_outage_targets, run_in_netns, skip_without_sitl

pytestmark = pytest.mark.sitl


@skip_without_sitl()
@pytest.mark.parametrize("mode", ["gps_input", "vision_position"])
def test_arm_on_the_ground_lose_gnss_in_flight_and_get_it_back(mode):
    r, text, returncode = run_in_netns(REPO / "tools/sitl/fly_e2e.py", "--binary", BINARY, "--mode", mode)
    assert "error" not in r, text
    # every line of the shipped file exists in this firmware and reads back as written
    assert r["params_checked"] >= 15, text
    assert r["params_missing"] == [], text
    assert r["params_differ"] == {}, text
    # arming on the ground, GNSS good, no PBVS lock yet, the arming checks at their default
    assert r["arming_check"] == 1.0, text
    assert r["armed_after_s"] < 10.0, text
    assert not r["prearm_texts"], text
    # 60 s without GNSS near the landmark, then GNSS back: still GUIDED and armed, and the daemon
    # switched the FC back to GNSS
    assert_gnss_outage_targets(r, text)
    assert r["stayed_guided_armed"], text
    assert r["switch_back_after_release_s"] is not None, text
    assert r["ok"], text
    assert returncode == 0, text

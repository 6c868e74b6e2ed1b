"""ArduCopter SITL (marker ``sitl``): GNSS spoofed through SITL's own GPS simulation near the landmark.

Skipped unless ARDUPILOT_SITL names a binary (docs/sitl.md). tools/sitl/fly_e2e.py ``--spoof``
inside ``unshare -rn``: the user's chain as in test_sitl_end_to_end.py (the shipped parameter
file whole, the daemon through ``pbvs-companion sim --realtime --fc-endpoint tcp:127.0.0.1:5762
--truth-from-fc``, GUIDED, arm, take off), then, with PBVS locked and GNSS good, GPS1's fix walked
away at 0.5 m/s for 40 s by SIM_GPS1_GLTCH_X/Y and put back, in either output mode. About 5 min
each.
"""

from __future__ import annotations

import pytest
from sitl_support import BINARY, REPO, assert_gnss_spoof_targets, run_in_netns, skip_without_sitl

pytestmark = pytest.mark.sitl


@skip_without_sitl()
@pytest.mark.parametrize("mode", ["gps_input", "vision_position"])
def test_gnss_spoofed_near_the_landmark_the_ekf_follows_pbvs(mode):
    # gps_input switches GPS_PRIMARY onto the PBVS instance, vision_position the EKF source set.
    args = ("--binary", BINARY, "--mode", mode, "--spoof", "--duration", "300")
    r, text, returncode = run_in_netns(REPO / "tools/sitl/fly_e2e.py", *args)
    assert "error" not in r, text
    assert r["params_missing"] == [], text
    assert r["params_differ"] == {}, text
    assert_gnss_spoof_targets(r, text)
    assert r["stayed_guided_armed"], text
    assert r["switch_back_after_release_s"] is not None, text
    assert r["ok"], text
    assert returncode == 0, text

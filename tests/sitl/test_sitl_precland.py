"""ArduCopter SITL (marker ``sitl``): LAND onto a PBVS landmark by precision landing (issue 26).

Skipped unless ARDUPILOT_SITL names a binary (docs/sitl.md). The test runs tools/sitl/fly_precland.py
inside ``unshare -rn``: SITL loaded with the shipped ardupilot-gps_input.parm and the shipped
precision-landing add-on ardupilot-precland.parm (PLND_ENABLED 1, PLND_TYPE 1) whole, the daemon
through ``pbvs-companion sim --scenario land-on-landmark --realtime --fc-endpoint tcp:127.0.0.1:5762
--truth-from-fc``; GUIDED to 10 m, 1.5 m off the pad, then LAND. About 3 min.
"""

from __future__ import annotations

import pytest
from sitl_support import BINARY, REPO, run_in_netns, skip_without_sitl

pytestmark = pytest.mark.sitl


@skip_without_sitl()
def test_land_ends_on_the_landmark_the_daemon_sends_as_landing_target():
    r, text, returncode = run_in_netns(REPO / "tools/sitl/fly_precland.py", "--binary", BINARY, timeout_s=600.0)
    assert "error" not in r, text
    # every line of both shipped files exists in this firmware and reads back as written
    assert r["params_missing"] == [], text
    assert r["params_differ"] == {}, text
    assert r["precland_params_missing"] == [], text
    assert r["precland_params_differ"] == {}, text
    # AC_PrecLand took the daemon's LANDING_TARGET: its estimator initialised ("PrecLand: Target
    # Found") and SYS_STATUS reports the sensor present, enabled and healthy
    assert r["target_found_after_hover_s"] is not None, text
    assert r["precland_healthy"], text
    # LAND from 10 m up, 1.5 m off the pad, ends on it
    assert r["before_land_from_pad_m"] > 0.8, text
    assert r["landing_error_m"] <= 0.5, text
    assert r["ok"], text
    assert returncode == 0, text

"""ArduCopter SITL acceptance (marker ``sitl``): skipped unless ARDUPILOT_SITL names a binary."""

from __future__ import annotations

import json

import pytest
from sitl_support import BINARY, REPO, run_in_netns, skip_without_sitl

pytestmark = pytest.mark.sitl


def _mavsdk_missing() -> str | None:
    try:
        import mavsdk.asyncio  # noqa: F401  (mavsdk>=4, the native binding)
    except ImportError:
        return "mavsdk>=4 not installed (pip install '.[sitl]')"
    return None


def _run(*extra: str) -> tuple[dict, int]:
    """One sitl_check.py run in its own network namespace: its JSON result and exit status."""
    result, _, returncode = run_in_netns(REPO / "tools/sitl/sitl_check.py", "--binary", BINARY, *extra)
    return result, returncode


skip_without_sitl_and_mavsdk = skip_without_sitl(_mavsdk_missing())


@skip_without_sitl_and_mavsdk
def test_ekf_accepts_gps_input_and_tracks_truth_while_gnss_degraded():
    result, returncode = _run()
    assert "error" not in result, json.dumps(result)
    assert not result["params_missing"], json.dumps(result)  # every name in our parm files exists on this firmware
    assert result["gps_primary_degraded"] == 1, json.dumps(result)  # the handover put the EKF on GPS2 (GPS_INPUT)
    # While GNSS is disabled: EKF_STATUS_REPORT keeps an absolute position, no glitch / const-pos mode,
    # the position innovation test ratio stays below its gate, and no EKF/GPS complaint is printed.
    assert result["ekf_reports"] > 10, json.dumps(result)
    assert result["flags_ok"], json.dumps(result)
    assert result["max_pos_test_ratio"] < 1.0, json.dumps(result)
    assert not result["glitch_text"], json.dumps(result)
    assert not result["bad_texts"], json.dumps(result)
    assert result["samples"] > 10, json.dumps(result)
    assert result["max_err_m"] <= 2.0, json.dumps(result)  # GLOBAL_POSITION_INT vs SIMSTATE
    assert result["mission_done"], json.dumps(result)
    assert returncode == 0, json.dumps(result)


@skip_without_sitl_and_mavsdk
def test_control_run_without_the_handover_fails_the_same_checks():
    """Negative control: GPS_PRIMARY stays on the disabled GPS1, and the checks above must catch it."""
    result, returncode = _run("--control")
    assert "error" not in result, json.dumps(result)
    assert result["gps_primary_degraded"] == 0, json.dumps(result)
    assert not result["flags_ok"] or result["bad_texts"] or result["max_pos_test_ratio"] >= 1.0, json.dumps(result)
    assert not result["ok"], json.dumps(result)
    assert returncode == 1, json.dumps(result)

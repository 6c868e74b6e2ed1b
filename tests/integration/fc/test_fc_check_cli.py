"""``pbvs-companion fc-check`` against the autopilot test peer: it names each disagreeing parameter."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import pytest

from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.fc.paramfile import shipped_params
from pbvs_companion.sim.fc_peer import AutopilotPeer
from pbvs_companion.sim.user_config import replace_in_section

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[3]


async def _fc_check(*args: str) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "pbvs_companion", "fc-check", *args,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    out, err = await asyncio.wait_for(proc.communicate(), 60)
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


def _peer_with(autopilot: str, mode: str, **changes: float | None) -> AutopilotPeer:
    peer = AutopilotPeer("udp:127.0.0.1:0", autopilot)  # type: ignore[arg-type]
    for spec in shipped_params(autopilot, mode):
        peer.params[spec.name] = spec.value
        if autopilot == "px4" and float(spec.value).is_integer():
            peer.param_types[spec.name] = mavlink2.MAV_PARAM_TYPE_INT32
    for name, value in changes.items():
        if value is None:
            peer.params.pop(name)
        else:
            peer.params[name] = value
    return peer


async def _fc_check_peer(peer: AutopilotPeer, mode: str) -> tuple[int, str, str]:
    """``fc-check --mode MODE`` against ``peer``, started for the check and stopped after it."""
    await peer.start()
    try:
        return await _fc_check("--endpoint", f"udpout:127.0.0.1:{peer.port}", "--mode", mode)
    finally:
        await peer.stop()


async def test_fc_matching_the_shipped_file_passes():
    peer = _peer_with("ardupilot", "gps_input", SERIAL2_BAUD=115.0)
    code, out, err = await _fc_check_peer(peer, "gps_input")
    assert code == 0, out + err
    assert "ardupilot (system 1)" in out
    assert "ok       GPS2_TYPE = 14" in out
    assert "adapt    SERIAL2_BAUD = 115 (the file has 921" in out  # wiring: shown, not failed
    assert out.rstrip().endswith("PASS")


async def test_the_issues_fc_is_named_parameter_by_parameter():
    """The issue's set-up: the vision lines loaded in gps_input mode, and a parameter this firmware lacks."""
    peer = _peer_with("ardupilot", "gps_input", VISO_TYPE=1.0, EK3_SRC2_POSXY=6.0, GPS_AUTO_SWITCH=None)
    code, out, _ = await _fc_check_peer(peer, "gps_input")
    assert code == 1
    assert "differs  VISO_TYPE = 1, expected 0 for gps_input" in out
    assert "differs  EK3_SRC2_POSXY = 6, expected 0 for gps_input" in out
    assert "missing  GPS_AUTO_SWITCH: this firmware has no such parameter (expected 0)" in out
    assert "2 differ, 1 missing" in out
    assert "FAIL" in out


async def test_px4_bytewise_integers_are_decoded():
    peer = _peer_with("px4", "vision_position", EKF2_EV_CTRL=15.0)
    code, out, _ = await _fc_check_peer(peer, "vision_position")
    assert code == 1
    assert "px4 (system 1)" in out
    assert "ok       MAV_1_CONFIG = 102" in out  # an INT32 sent bytewise reads as 102, not 1.4e-43
    assert "differs  EKF2_EV_CTRL = 15, expected 5 for vision_position" in out


async def test_no_fc_and_bad_input_exit_codes(tmp_path):
    code, _, err = await _fc_check("--endpoint", "udpout:127.0.0.1:9", "--timeout", "0.5")
    assert code == 1
    assert "no autopilot HEARTBEAT on udpout:127.0.0.1:9 within 0.5 s" in err
    code, _, err = await _fc_check("--endpoint", "nonsense")
    assert code == 2
    assert err.count("\n") == 1
    assert "Traceback" not in err
    saved = tmp_path / "saved.parm"
    saved.write_text("VISO_TYPE,1\nGPS2_TYPE,14\n")
    code, out, _ = await _fc_check("--saved", str(saved), "--autopilot", "ardupilot", "--mode", "gps_input")
    assert code == 1
    assert "differs  VISO_TYPE = 1, expected 0 for gps_input" in out
    code, _, err = await _fc_check("--saved", str(saved), "--mode", "gps_input")
    assert code == 2
    assert "--saved needs --autopilot" in err


async def test_px4_agp_slot_id_must_be_the_daemons_sensor_id(tmp_path):
    """EKF2_AGP0_ID is checked against fc.output.sensor_id: a mismatch would never be fused."""
    saved = tmp_path / "px4.params"
    lines = [f"1\t1\t{s.name}\t{s.value:g}\t6" for s in shipped_params("px4", "global_position_sensor")]
    saved.write_text("\n".join(lines) + "\n")
    args = ("--saved", str(saved), "--autopilot", "px4", "--mode", "global_position_sensor")
    code, out, _ = await _fc_check(*args)
    assert code == 0, out  # the shipped file with the default sensor_id (1)
    config = tmp_path / "pbvs.toml"  # the shipped config with another slot ID
    shipped = (REPO / "config/pbvs.toml").read_text()
    config.write_text(shipped.replace("[fc.output]\n", "[fc.output]\nsensor_id = 2\n", 1))
    code, out, _ = await _fc_check("--config", str(config), *args)
    assert code == 1, out
    assert "differs  EKF2_AGP0_ID = 1, expected 2 for global_position_sensor" in out


async def test_with_precision_landing_on_the_add_on_is_checked_too(tmp_path):
    """[fc.landing_target] enabled: an ArduPilot without ardupilot-precland.parm's lines fails."""
    saved = tmp_path / "saved.parm"
    saved.write_text("\n".join(f"{s.name},{s.value:g}" for s in shipped_params("ardupilot", "gps_input")) + "\n")
    args = ("--saved", str(saved), "--autopilot", "ardupilot")
    config = tmp_path / "pbvs.toml"
    shipped = (REPO / "config/pbvs.toml").read_text()
    config.write_text(replace_in_section(shipped, "fc.landing_target", "enabled = false", "enabled = true"))
    code, out, _ = await _fc_check("--config", str(config), *args)
    assert code == 1, out
    assert "missing  PLND_TYPE" in out
    assert "ardupilot-precland.parm" in out
    from pbvs_companion.fc.paramfile import load_param_file, precland_param_path

    with saved.open("a") as f:
        f.writelines(f"{s.name},{s.value:g}\n" for s in load_param_file(precland_param_path()))
    code, out, _ = await _fc_check("--config", str(config), *args)
    assert code == 0, out
    code, out, _ = await _fc_check(*args)  # the shipped config: precision landing off, no add-on expected
    assert code == 0, out
    assert "PLND_" not in out

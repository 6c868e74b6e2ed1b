"""ArduCopter SITL (marker ``sitl``): the operator's commands from a ground station, routed by ArduPilot.

Skipped unless ARDUPILOT_SITL names a binary (docs/sitl.md). The test runs this file as a script
inside ``unshare -rn``: SITL boots, ``pbvs-companion run`` (the shipped config/pbvs.toml edited as
docs/operator.md tells a user) connects on SITL's tcp:5762, and a ground station (sysid 255) on
tcp:5760 sends COMMAND_LONG MAV_CMD_USER_1 addressed to the companion (1/191). ArduPilot forwards a
message for its own system but another component only on a link where it has heard that
component (MAVLink_routing.cpp, learn_route: any message from 1/191; the daemon's HEARTBEAT does
it), and the companion's COMMAND_ACK to 255 only where it has heard 255 (the GCS's HEARTBEAT).
It prints one JSON line.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sitl_support import BINARY, REPO, run_in_netns, skip_without_sitl

pytestmark = pytest.mark.sitl

MAV_CMD_USER_1 = 31010
COMPANION = (1, 191)
GCS = (255, 190)
STRANGER = 77  # a sysid not in fc.operator.command_sysids
ACK_BUDGET_S = 0.5
OVERRIDES = "FS_GCS_ENABLE 0\n"
# The RC switch (docs/operator.md): scripting on, RC7 a Scripting1 switch.
RC_OVERRIDES = "SCR_ENABLE 1\nRC7_OPTION 300\n"
OUTCOME = re.compile(r"^PBVS [a-z ]+(: accepted| refused: )")
# (label, RC7 PWM, what the companion then tells the GCS)
SWITCH = (
    ("high_engage", 2000, "PBVS engage refused: no lock"),
    ("low_release", 1000, "PBVS release: accepted"),
    ("middle_automatic", 1500, "PBVS automatic: accepted"),
)
# (label, source sysid, param1): the order the operator would try them in.
COMMANDS = (
    ("engage_without_lock", GCS[0], 1.0),
    ("shadow_only", GCS[0], 3.0),
    ("automatic", GCS[0], 0.0),
    ("release", GCS[0], 2.0),
    ("engage_from_stranger", STRANGER, 1.0),
)


@skip_without_sitl()
def test_gcs_commands_reach_the_daemon_through_arducopter_and_are_acked_through_it():
    r, text, _ = run_in_netns(__file__, "--binary", BINARY, timeout_s=300.0)
    assert "error" not in r, text
    acks = r["acks"]
    # Every command was answered by the companion itself (ArduPilot forwarded it, did not answer
    # it as its own), through SITL, within the budget.
    for label, _sysid, _p1 in COMMANDS:
        ack = acks[label]
        assert ack is not None, f"{label}: no ACK; {text}"
        assert ack["from"] == list(COMPANION), f"{label}: {text}"
        assert ack["command"] == MAV_CMD_USER_1, f"{label}: {text}"
        assert ack["latency_s"] <= ACK_BUDGET_S, f"{label}: {text}"
    # Engage without a lock: denied (MAV_RESULT_DENIED 2) with its reason, NO_LOCK (1), and told.
    assert (acks["engage_without_lock"]["result"], acks["engage_without_lock"]["reason"]) == (2, 1), text
    assert any("engage refused: no lock" in t for t in r["statustexts"]), text
    for label in ("shadow_only", "automatic", "release"):
        assert (acks[label]["result"], acks[label]["reason"]) == (0, 0), f"{label}: {text}"
    # A sysid the config does not allow: denied, SENDER_NOT_ALLOWED (2), ACKed to that sender.
    assert (acks["engage_from_stranger"]["result"], acks["engage_from_stranger"]["reason"]) == (2, 2), text
    assert acks["engage_from_stranger"]["to"] == [STRANGER, GCS[1]], text
    # Before the companion had spoken, ArduPilot had no route to 1/191 and answered itself.
    assert r["before_companion"] is not None, text
    assert r["before_companion"]["from"] == [1, 1], text
    # The daemon logged each one (the stranger's in the refused-sender summary) and kept running.
    assert r["daemon_log_commands"] >= len(COMMANDS) - 1, text
    assert r["daemon_log_refused_senders"] == 1, text
    assert r["daemon_running_at_end"], text
    assert r["tracebacks"] == 0, text
    assert r["ok"], text


@skip_without_sitl()
def test_an_rc_switch_sends_the_commands_through_the_shipped_lua_script():
    r, text, _ = run_in_netns(__file__, "--binary", BINARY, "--rc", timeout_s=300.0)
    assert "error" not in r, text
    # Each switch position reached the daemon as a command from the autopilot (1/1) and its
    # answer reached the GCS as the companion's STATUSTEXT within the budget.
    for label, _pwm, expect in SWITCH:
        assert r["switch"][label]["told"] == [expect], f"{label}: {text}"  # one command per move
        assert r["switch"][label]["latency_s"] <= ACK_BUDGET_S, f"{label}: {text}"
    assert r["daemon_log_from_autopilot"] >= len(SWITCH), text
    assert not any(t.startswith(("Lua", "PBVS switch")) for t in r["statustexts"]), text
    assert r["daemon_running_at_end"], text
    assert r["tracebacks"] == 0, text
    assert r["ok"], text


# ---------------------------------------------------------------------------- the in-namespace driver
def _user_config(workdir: Path) -> Path:
    """The shipped config/pbvs.toml with what docs/operator.md has a user set: the FC's endpoint (here
    SITL's second port), and the status file and records where this user may write."""
    text = (REPO / "config/pbvs.toml").read_text()
    for old, new in (
        ('endpoint = "serial:/dev/ttyAMA0:921600"', 'endpoint = "tcp:127.0.0.1:5762"'),
        ('status_file = "/run/pbvs-companion/status.json"', f'status_file = "{workdir / "status.json"}"'),
        ('record_dir = "/var/lib/pbvs-companion/records"', f'record_dir = "{workdir / "records"}"'),
    ):
        assert old in text, f"config/pbvs.toml no longer has {old!r}"
        text = text.replace(old, new, 1)
    config = workdir / "pbvs.toml"
    config.write_text(text)
    return config


def _gcs():
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    deadline = time.monotonic() + 60.0
    while True:
        try:
            return mavutil.mavlink_connection(
                "tcp:127.0.0.1:5760", source_system=GCS[0], source_component=GCS[1], autoreconnect=False
            )
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError("SITL's tcp:5760") from None
            time.sleep(0.5)


def _command(gcs, sysid: int, param1: float, pump) -> dict | None:
    """Send MAV_CMD_USER_1 to the companion as ``sysid``: the first ACK to it within 1.5 s, or None."""
    n = len(pump.acks)
    gcs.mav.srcSystem = sysid
    t_sent = time.monotonic()
    gcs.mav.command_long_send(*COMPANION, MAV_CMD_USER_1, 0, param1, 0, 0, 0, 0, 0, 0)
    gcs.mav.srcSystem = GCS[0]
    pump(1.5)
    got = pump.acks[n:]
    if not got:
        return None
    t, src, ack = got[0]
    return {
        "from": list(src),
        "to": [ack.target_system, ack.target_component],
        "command": ack.command,
        "result": ack.result,
        "reason": ack.result_param2,
        "latency_s": round(t - t_sent, 3),
        "count": len(got),
    }


class _Pump:
    """The GCS's side: its HEARTBEAT each second, RC_CHANNELS_OVERRIDE of ``rc_pwm`` on RC7 at 10 Hz
    when set, and what it hears (HEARTBEAT sources, the companion's STATUSTEXTs, the ACKs)."""

    def __init__(self, gcs) -> None:
        self.gcs = gcs
        self.heard: dict = {}
        self.statustexts: list[tuple[float, str]] = []
        self.acks: list = []
        self.rc_pwm = 0
        self._hb_sent = self._rc_sent = 0.0

    def _send(self, now: float) -> None:
        mav = self.gcs.mav
        mav.srcSystem = GCS[0]
        if now - self._hb_sent >= 1.0:
            mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
            self._hb_sent = now
        if self.rc_pwm and now - self._rc_sent >= 0.1:
            channels = [0] * 6 + [self.rc_pwm] + [0] * 11  # 0: that channel is not overridden
            mav.rc_channels_override_send(1, 1, *channels)
            self._rc_sent = now

    def __call__(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._send(time.monotonic())
            msg = self.gcs.recv_match(blocking=True, timeout=0.02)
            if msg is None:
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                self.heard[src] = time.monotonic()
            elif kind == "STATUSTEXT" and (src == COMPANION or msg.text.startswith(("Lua", "PBVS switch"))):
                self.statustexts.append((time.monotonic(), msg.text))
            elif kind == "COMMAND_ACK" and msg.command == MAV_CMD_USER_1:
                self.acks.append((time.monotonic(), src, msg))


def _wait_for_companion(pump: _Pump) -> None:
    deadline = time.monotonic() + 120.0
    while COMPANION not in pump.heard:  # the daemon's HEARTBEAT, forwarded by ArduPilot
        if time.monotonic() > deadline:
            raise TimeoutError("the companion's HEARTBEAT through SITL")
        pump(0.5)
    pump(3.0)  # the daemon's FC link settles (streams, lock test)


def _send_commands(gcs, pump: _Pump, result: dict) -> None:
    _wait_for_companion(pump)
    result["acks"] = {label: _command(gcs, sysid, param1, pump) for label, sysid, param1 in COMMANDS}


def _flip_switch(pump: _Pump, result: dict) -> None:
    """RC7 (RC7_OPTION 300) through its positions; when each answer reached the GCS."""
    pump.rc_pwm = 1500
    _wait_for_companion(pump)
    pump(2.0)  # SITL's own RC7 to the middle: the script's first move (its reading at boot is not sent)
    result["switch"] = {}
    for label, pwm, _expect in SWITCH:
        n = len(pump.statustexts)
        t_moved = time.monotonic()
        pump.rc_pwm = pwm
        pump(2.0)
        told = [(t, text) for t, text in pump.statustexts[n:] if OUTCOME.search(text)]
        result["switch"][label] = {
            "told": [text for _, text in told],
            "latency_s": round(told[0][0] - t_moved, 3) if told else None,
        }


def _drive(result: dict, workdir: Path, rc: bool) -> None:
    config = _user_config(workdir)
    log_path = workdir / "daemon.log"
    gcs = _gcs()
    pump = _Pump(gcs)
    pump(3.0)
    if not rc:
        # Before the companion has spoken ArduPilot has no route to 1/191: it takes the command as
        # its own (and answers it) instead of forwarding it.
        result["before_companion"] = _command(gcs, GCS[0], 3.0, pump)
    with log_path.open("w") as log:
        daemon = subprocess.Popen(
            [sys.executable, "-m", "pbvs_companion", "run", "--config", str(config)],
            cwd=workdir, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        if rc:
            _flip_switch(pump, result)
            moves = result["switch"].values()
            result["ok"] = all(v["latency_s"] is not None and v["latency_s"] <= ACK_BUDGET_S for v in moves)
        else:
            _send_commands(gcs, pump, result)
            result["ok"] = all(a is not None and a["latency_s"] <= ACK_BUDGET_S for a in result["acks"].values())
        result["daemon_running_at_end"] = daemon.poll() is None
        result["statustexts"] = [text for _, text in pump.statustexts]
    finally:
        gcs.close()
        daemon.send_signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            daemon.wait(20.0)
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()
        output = log_path.read_text(errors="replace")
        result["tracebacks"] = output.count("Traceback")
        result["daemon_log_commands"] = output.count("operator command ")
        result["daemon_log_refused_senders"] = output.count(f"mavlink {STRANGER}/{GCS[1]}: sender not allowed")
        result["daemon_log_from_autopilot"] = output.count("from mavlink 1/1")
        result["daemon_log_tail"] = output[-1500:] if not result.get("ok") else ""


def _install_script(copter_parm: Path, workdir: Path) -> None:
    """The shipped switch script and ArduPilot's own MAVLink Lua module (from the user's tree, as
    docs/operator.md tells a user) in SITL's scripts/ directory."""
    modules = copter_parm.parents[3] / "libraries/AP_Scripting/modules/MAVLink"
    scripts = workdir / "scripts"
    shutil.copytree(modules, scripts / "modules/MAVLink")
    shutil.copy(REPO / "config/ardupilot-pbvs-switch.lua", scripts)


def _driver() -> int:
    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "tools/sitl"))
    from sitl_check import ardupilot_workdir, print_result, reported, with_sitl

    parser = argparse.ArgumentParser()
    parser.add_argument("--binary", required=True)
    parser.add_argument("--keep", action="store_true")
    parser.add_argument("--rc", action="store_true", help="the RC switch through config/ardupilot-pbvs-switch.lua")
    args = parser.parse_args()
    prepared = ardupilot_workdir(args.binary, "pbvs-sitl-operator-")
    if prepared is None:
        return 2
    base, workdir = prepared
    overrides = workdir / "operator-overrides.parm"
    overrides.write_text(OVERRIDES + (RC_OVERRIDES if args.rc else ""))
    if args.rc:
        _install_script(base, workdir)

    def drive() -> dict:
        return reported(lambda result: _drive(result, workdir, args.rc))

    result = with_sitl(args.binary, workdir, [base, overrides], drive, extra_args=("--serial0", "tcp:0"))
    return print_result(result, workdir, args.keep)


if __name__ == "__main__":
    sys.exit(_driver())

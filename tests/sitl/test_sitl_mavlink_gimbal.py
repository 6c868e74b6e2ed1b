"""ArduCopter SITL (marker ``sitl``): the MAVLink gimbal backend against ArduPilot's own servo mount.

Skipped unless ARDUPILOT_SITL names a binary (docs/sitl.md). The test runs this file as a script
inside ``unshare -rn`` (a network namespace with only ``lo``): SITL boots with a servo mount set
up as ArduPilot's autotest does (``setup_servo_mount``: MNT1_TYPE 1, SERVO5/6/7_FUNCTION 8/7/6),
the daemon's FcLink connects on tcp:5760 and a MavlinkGimbal on it takes primary control through
ArduPilot's gimbal manager, points the mount at a few targets by rate commands alone (a
proportional loop on the attitude it reads back), holds each, and stops; it prints one JSON line.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import statistics
import subprocess
import sys
import time

import pytest
from sitl_support import BINARY, REPO, skip_without_sitl

pytestmark = pytest.mark.sitl

# (yaw, pitch) targets in degrees, vehicle yaw frame: right and down, left and further down, back.
TARGETS_DEG = ((20.0, -30.0), (-35.0, -60.0), (0.0, -10.0))
TOLERANCE_DEG = 1.0
# SITL-only parameters (after ArduPilot's copter.parm): a roll/pitch/yaw servo mount on SERVO5-7,
# as Tools/autotest/arducopter.py's setup_servo_mount (its RC6_OPTION left out: no RC targeting).
OVERRIDES = """FS_GCS_ENABLE 0
MNT1_TYPE 1
MNT1_PITCH_MIN -90
MNT1_PITCH_MAX 20
MNT1_YAW_MIN -90
MNT1_YAW_MAX 90
SERVO5_FUNCTION 8
SERVO6_FUNCTION 7
SERVO7_FUNCTION 6
"""


@skip_without_sitl()
def test_the_mavlink_backend_points_arducopters_servo_mount_by_rate_and_reads_it_back():
    proc = subprocess.run(
        ["unshare", "-rn", sys.executable, __file__, "--binary", BINARY],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"no result: {proc.stderr[-3000:]}"
    print(lines[-1])  # the measured figures: shown with pytest -rP
    result = json.loads(lines[-1])
    text = json.dumps(result)
    assert "error" not in result, text
    # ArduPilot's manager answered: gimbal device 1 of the autopilot, control taken by this companion.
    assert result["gimbal_device_id"] == 1, text
    assert result["primary_after_take"] == [1, 191], text
    # Every target reached by rate commands and read back within 1 deg, yaw in the vehicle frame.
    for target in result["targets"]:
        assert target["reached"], text
        assert target["max_error_deg"] <= TOLERANCE_DEG, text
    assert result["yaw_frame"] == "vehicle", text
    # The rates moved the mount the right way (positive pitch rate up, positive yaw rate right).
    assert result["sign_pitch_up_deg"] > 2.0, text
    assert result["sign_yaw_right_deg"] > 2.0, text
    # Control held for the whole run, never taken over; released on stop.
    assert result["control_lost_samples"] == 0, text
    assert result["takeovers"] == 0, text
    assert result["primary_after_stop"] == [0, 0], text
    assert result["attitude_rate_hz"] >= 20.0, text
    assert result["ok"], text


# ---------------------------------------------------------------------------- the in-namespace driver
async def _wait(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        await asyncio.sleep(0.05)


async def _drive(result: dict) -> None:
    from pbvs_companion.config.fc import FcConfig
    from pbvs_companion.config.gimbal import MavlinkGimbalConfig
    from pbvs_companion.fc import FcLink
    from pbvs_companion.gimbal.mavlink_link import MavlinkGimbal
    from pbvs_companion.messages import GimbalAttitude, RateCommand
    from pbvs_companion.reconnect import LinkState

    latest: list[tuple[float, GimbalAttitude]] = []  # (arrival, attitude)
    statuses: list[tuple[float, tuple[int, int]]] = []
    fc = FcLink(FcConfig.model_validate({"endpoint": "tcp:127.0.0.1:5760"}))
    gimbal = MavlinkGimbal(
        MavlinkGimbalConfig(attitude_rate_hz=50.0), fc, on_message=lambda a: latest.append((time.monotonic(), a))
    )

    def on_fc(msg, _t_ns) -> None:
        if msg.get_type() == "GIMBAL_MANAGER_STATUS":
            statuses.append((time.monotonic(), (msg.primary_control_sysid, msg.primary_control_compid)))

    fc.on_message(on_fc)
    await fc.start()
    try:
        await _wait(lambda: fc.state is LinkState.UP, 120, "FC link up")
        await gimbal.start()
        await _wait(lambda: gimbal.state is LinkState.UP, 60, "mavlink gimbal up")
        t_up = time.monotonic()
        await _wait(lambda: any(t > t_up for t, _ in statuses), 10, "a GIMBAL_MANAGER_STATUS")
        result["primary_after_take"] = list(statuses[-1][1])
        result["gimbal_device_id"] = gimbal.health().gimbal_device_id

        def angles() -> tuple[float, float]:
            att = latest[-1][1]
            return math.degrees(att.yaw_rad), math.degrees(att.pitch_rad)

        lost = 0

        async def hold(rate_yaw: float, rate_pitch: float, seconds: float) -> None:
            nonlocal lost
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                lost += not gimbal.health().control_held
                gimbal.send(RateCommand(math.radians(rate_yaw), math.radians(rate_pitch)))
                await asyncio.sleep(0.05)

        # Signs: 1 s at +10 deg/s pitch, then 1 s at +10 deg/s yaw, from the neutral pose.
        _, p0 = angles()
        await hold(0.0, 10.0, 1.0)
        await hold(0.0, 0.0, 0.5)
        y1, p1 = angles()
        await hold(10.0, 0.0, 1.0)
        await hold(0.0, 0.0, 0.5)
        y2, _ = angles()
        result["sign_pitch_up_deg"] = p1 - p0
        result["sign_yaw_right_deg"] = y2 - y1

        targets = []
        for yaw_t, pitch_t in TARGETS_DEG:
            reached = False
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline:
                yaw, pitch = angles()
                e_yaw, e_pitch = yaw_t - yaw, pitch_t - pitch
                if abs(e_yaw) < 0.2 and abs(e_pitch) < 0.2:
                    reached = True
                    break
                # Rate commands only: a proportional loop, 2 /s, saturated at 30 deg/s.
                clip = lambda v: max(-30.0, min(30.0, 2.0 * v))  # noqa: E731
                await hold(clip(e_yaw), clip(e_pitch), 0.05)
            t_hold = time.monotonic()
            await hold(0.0, 0.0, 2.0)
            held = [a for t, a in latest[-200:] if t >= t_hold + 0.5]  # after the last rate has settled
            errors = [max(abs(math.degrees(a.yaw_rad) - yaw_t), abs(math.degrees(a.pitch_rad) - pitch_t)) for a in held]
            targets.append(
                {
                    "target_deg": [yaw_t, pitch_t],
                    "reached": reached,
                    "samples": len(errors),
                    "max_error_deg": max(errors) if errors else math.inf,
                    "median_error_deg": statistics.median(errors) if errors else math.inf,
                }
            )
        result["targets"] = targets
        health = gimbal.health()
        result["control_lost_samples"] = lost
        result["takeovers"] = health.counters.takeovers
        result["attitude_rate_hz"] = health.attitude_rate_hz
        result["yaw_frame"] = health.yaw_frame
        result["refused"] = dict(health.counters.attitudes_refused)
        t_stop = time.monotonic()
        await gimbal.stop()
        fc.send_command_long(512, 281)  # MAV_CMD_REQUEST_MESSAGE GIMBAL_MANAGER_STATUS: who holds it now
        await _wait(lambda: any(t > t_stop for t, _ in statuses), 10, "a status after the release")
        result["primary_after_stop"] = list(statuses[-1][1])
        result["manager_state_after_stop"] = gimbal.manager_state.value
        result["ok"] = all(t["reached"] and t["max_error_deg"] <= TOLERANCE_DEG for t in targets)
    finally:
        await gimbal.stop()
        await fc.stop()


def _driver() -> int:
    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "tools/sitl"))
    from sitl_check import ardupilot_workdir, print_result, with_sitl

    parser = argparse.ArgumentParser()
    parser.add_argument("--binary", required=True)
    parser.add_argument("--keep", action="store_true")
    args = parser.parse_args()
    prepared = ardupilot_workdir(args.binary, "pbvs-sitl-gimbal-")
    if prepared is None:
        return 2
    base, workdir = prepared
    overrides = workdir / "mount-overrides.parm"
    overrides.write_text(OVERRIDES)

    def drive() -> dict:
        result: dict = {"ok": False}
        try:
            asyncio.run(_drive(result))
        except TimeoutError as exc:
            result["error"] = f"timed out waiting for {exc}"
        except Exception as exc:  # report, never a bare traceback in place of the JSON line
            result["error"] = f"{type(exc).__name__}: {exc}"
        return result

    result = with_sitl(args.binary, workdir, [base, overrides], drive, extra_args=("--serial0", "tcp:0"))
    return print_result(result, workdir, args.keep)


if __name__ == "__main__":
    sys.exit(_driver())

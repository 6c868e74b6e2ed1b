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
import contextlib
import json
import math
import statistics
import subprocess
import sys
import time
from pathlib import Path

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


@skip_without_sitl()
def test_the_daemon_run_as_the_user_runs_it_takes_the_mount_and_gives_it_back_on_sigterm():
    proc = subprocess.run(
        ["unshare", "-rn", sys.executable, __file__, "--binary", BINARY, "--daemon"],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"no result: {proc.stderr[-3000:]}"
    print(lines[-1])
    result = json.loads(lines[-1])
    text = json.dumps(result)
    assert "error" not in result, text
    # `pbvs-companion run` with gimbal.backend = "mavlink" took primary control as 1/191 ...
    assert result["primary_while_running"] == [1, 191], text
    # ... and drove the mount (no landmark in view: the search moves it) ...
    assert result["mount_travel_deg"] > 5.0, text
    # ... and on SIGTERM exited cleanly within its stop budget and handed control back.
    assert result["daemon_returncode"] == 0, text
    assert result["exit_after_sigterm_s"] <= 10.0, text
    assert result["primary_after_sigterm"] == [0, 0], text
    assert result["tracebacks"] == 0, text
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


def _user_config(workdir: Path) -> Path:
    """The shipped config/pbvs.toml, edited as docs/gimbals-mavlink.md tells a user: the MAVLink
    backend, SITL's second port, a video file as the camera and a landmark 20 m north of home."""
    import cv2
    import numpy as np
    from sitl_check import HOME

    video = workdir / "no-landmark.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (1920, 1080))
    rng = np.random.default_rng(1)
    for _ in range(30):
        writer.write(rng.integers(60, 90, (1080, 1920, 3), dtype=np.uint8))
    writer.release()
    text = (REPO / "config/pbvs.toml").read_text()
    lat, lon = HOME[0] + 20.0 / 111_320.0, HOME[1]
    for old, new in (
        ('backend = "stm32"', 'backend = "mavlink"'),
        ('source = "0"', f'source = "{video}"'),
        ('endpoint = "serial:/dev/ttyAMA0:921600"', 'endpoint = "tcp:127.0.0.1:5762"'),
        ("lat_deg = 26.054807", f"lat_deg = {lat:.7f}"),
        ("lon_deg = 119.198058", f"lon_deg = {lon:.7f}"),
        ("alt_m = 10.0", f"alt_m = {HOME[2] + 2.0:.1f}"),
        ('status_file = "/run/pbvs-companion/status.json"', f'status_file = "{workdir / "status.json"}"'),
        ('record_dir = "/var/lib/pbvs-companion/records"', f'record_dir = "{workdir / "records"}"'),
    ):
        assert old in text, f"config/pbvs.toml no longer has {old!r}"
        text = text.replace(old, new, 1)
    config = workdir / "pbvs-mavlink.toml"
    config.write_text(text)
    return config


async def _drive_daemon(result: dict, workdir: Path) -> None:
    import signal

    from pbvs_companion.config.fc import FcConfig
    from pbvs_companion.fc import FcLink
    from pbvs_companion.reconnect import LinkState

    statuses: list[tuple[float, tuple[int, int]]] = []
    angles: list[tuple[float, float]] = []
    # A ground station on SITL's first port, as a separate component (190) from the daemon's 191.
    fc = FcLink(FcConfig.model_validate({"endpoint": "tcp:127.0.0.1:5760", "source_component": 190}))

    def on_fc(msg, _t_ns) -> None:
        if msg.get_type() == "GIMBAL_MANAGER_STATUS":
            statuses.append((time.monotonic(), (msg.primary_control_sysid, msg.primary_control_compid)))
        elif msg.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            w, x, y, z = msg.q
            pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x)))))
            yaw = math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))
            angles.append((yaw, pitch))

    fc.on_message(on_fc)
    config = _user_config(workdir)
    await fc.start()
    log = (workdir / "daemon.log").open("w")
    daemon = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "pbvs_companion", "run", "--config", str(config),
        cwd=workdir, stdout=log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        await _wait(lambda: fc.state is LinkState.UP, 120, "FC link up")
        fc.send_command_long(511, 281, 500_000, retry_key="status-stream")  # GIMBAL_MANAGER_STATUS 2 Hz
        fc.send_command_long(511, 285, 100_000, retry_key="attitude-stream")  # GIMBAL_DEVICE_ATTITUDE_STATUS 10 Hz
        await _wait(lambda: statuses and statuses[-1][1] == (1, 191), 90, "the daemon taking primary control")
        result["primary_while_running"] = list(statuses[-1][1])
        n0 = len(angles)
        await asyncio.sleep(6.0)
        seen = angles[n0:]
        result["mount_samples"] = len(seen)
        result["mount_travel_deg"] = (
            max(max(y for y, _ in seen) - min(y for y, _ in seen), max(p for _, p in seen) - min(p for _, p in seen))
            if seen
            else 0.0
        )
        t_term = time.monotonic()
        daemon.send_signal(signal.SIGTERM)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(daemon.wait(), 20.0)
        result["exit_after_sigterm_s"] = round(time.monotonic() - t_term, 2)
        result["daemon_returncode"] = daemon.returncode
        fc.send_command_long(512, 281, retry_key="status-request")
        await _wait(lambda: any(t > t_term + 0.1 for t, _ in statuses), 10, "a status after SIGTERM")
        result["primary_after_sigterm"] = list(statuses[-1][1])
        result["ok"] = (
            result["primary_while_running"] == [1, 191]
            and result["daemon_returncode"] == 0
            and result["primary_after_sigterm"] == [0, 0]
        )
    finally:
        if daemon.returncode is None:
            daemon.kill()
            await daemon.wait()
        log.close()
        output = (workdir / "daemon.log").read_text(errors="replace")
        result["tracebacks"] = output.count("Traceback")
        result["daemon_log_tail"] = output[-1500:] if not result.get("ok") else ""
        await fc.stop()


def _driver() -> int:
    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "tools/sitl"))
    from sitl_check import ardupilot_workdir, print_result, reported, with_sitl

    parser = argparse.ArgumentParser()
    parser.add_argument("--binary", required=True)
    parser.add_argument("--keep", action="store_true")
    parser.add_argument("--daemon", action="store_true", help="run `pbvs-companion run` on the mount instead")
    args = parser.parse_args()
    prepared = ardupilot_workdir(args.binary, "pbvs-sitl-gimbal-")
    if prepared is None:
        return 2
    base, workdir = prepared
    overrides = workdir / "mount-overrides.parm"
    overrides.write_text(OVERRIDES)

    def drive() -> dict:
        return reported(lambda result: asyncio.run(_drive_daemon(result, workdir) if args.daemon else _drive(result)))

    result = with_sitl(args.binary, workdir, [base, overrides], drive, extra_args=("--serial0", "tcp:0"))
    return print_result(result, workdir, args.keep)


if __name__ == "__main__":
    sys.exit(_driver())

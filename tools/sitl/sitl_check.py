"""ArduCopter SITL acceptance run for pbvs-companion's FC link (run it inside its own netns).

Usage (what tests/sitl does): ``unshare -rn python tools/sitl/sitl_check.py --binary $ARDUPILOT_SITL``.

Inside a fresh network namespace (only ``lo``, brought up here) and a fresh working directory it:

1. starts SITL with ``-w`` and ``config/ardupilot.parm`` + ``tools/sitl/sitl-overrides.parm``;
2. runs FcLink (gps_input, GPS2 + GPS_PRIMARY handover) on tcp:5760, fed with SIMSTATE truth plus
   0.5 m Gaussian noise, 100 ms old (the estimator itself is tested elsewhere: this run tests that
   the EKF *accepts* what the link sends);
3. waits for "EKF3 IMU0 is using GPS", flies a square mission with mavsdk (tcp:5762);
4. degrades GNSS with SIM_GPS1_ACC (h_acc) and then SIM_GPS1_ENABLE=0, restores it;
5. checks EKF_STATUS_REPORT flags and STATUSTEXT on a monitor link (tcp:5763): the EKF must keep
   an absolute horizontal position, report no GPS glitch, and GLOBAL_POSITION_INT must stay within
   2 m of SIMSTATE while GNSS is degraded (GLOBAL_POSITION_INT alone is no proof: it echoes
   GPS_INPUT even when rejected, hence the flags).

Prints one JSON line with the figures; exit status 0 only if every check passed.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import fcntl
import json
import math
import random
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from pbvs_companion.config.fc import FcConfig  # noqa: E402
from pbvs_companion.fc import FcLink  # noqa: E402
from pbvs_companion.fc.codec import MavCodec, mavlink2  # noqa: E402
from pbvs_companion.fc.encoders import GeoOrigin, ned_from_origin, offset_position  # noqa: E402
from pbvs_companion.fc.transport import ByteTransport, parse_endpoint  # noqa: E402
from pbvs_companion.messages import PositionEstimate  # noqa: E402

HOME = (-35.363261, 149.165230, 584.0, 353.0)
EKF_POS_HORIZ_ABS = 16
EKF_GPS_GLITCHING = 32768
EKF_UNINITIALIZED = 1024
MAX_ERR_M = 2.0
NOISE_M = 0.5
LATENCY_NS = 100_000_000


def bring_up_loopback() -> None:
    """``ip link set lo up`` without iproute2 (SIOCGIFFLAGS / SIOCSIFFLAGS)."""
    siocgifflags, siocsifflags, iff_up = 0x8913, 0x8914, 0x1
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        ifreq = struct.pack("16sH14s", b"lo", 0, b"\x00" * 14)
        flags = struct.unpack("16sH14s", fcntl.ioctl(s.fileno(), siocgifflags, ifreq))[1]
        fcntl.ioctl(s.fileno(), siocsifflags, struct.pack("16sH14s", b"lo", flags | iff_up, b"\x00" * 14))


class Monitor:
    """A plain MAVLink connection that records SIMSTATE, GLOBAL_POSITION_INT, EKF flags, STATUSTEXT."""

    def __init__(self, endpoint: str) -> None:
        self.codec = MavCodec(254, 190)
        self.transport = ByteTransport(parse_endpoint(endpoint), self._on_bytes)
        self.truth: tuple[int, float, float] | None = None
        self.gpi: tuple[int, float, float] | None = None
        self.ekf_flags: list[tuple[int, int]] = []
        self.texts: list[tuple[int, str]] = []
        self.errors_m: list[tuple[int, float]] = []

    def _on_bytes(self, data: bytes) -> None:
        now = time.monotonic_ns()
        for m in self.codec.feed(data):
            t = m.get_type()
            if t == "SIMSTATE":
                self.truth = (now, m.lat * 1e-7, m.lng * 1e-7)
            elif t == "GLOBAL_POSITION_INT":
                self.gpi = (now, m.lat * 1e-7, m.lon * 1e-7)
                if self.truth is not None and now - self.truth[0] < 300_000_000:
                    n, e, _ = ned_from_origin(
                        self.gpi[1], self.gpi[2], 0.0, GeoOrigin(self.truth[1], self.truth[2], 0.0)
                    )
                    self.errors_m.append((now, math.hypot(n, e)))
            elif t == "EKF_STATUS_REPORT":
                self.ekf_flags.append((now, m.flags))
            elif t == "STATUSTEXT":
                self.texts.append((now, m.text))
                print(f"SITL: {m.text}", file=sys.stderr)

    def send(self, msg: object) -> None:
        self.transport.write(self.codec.encode(msg))  # type: ignore[arg-type]

    def set_param(self, name: str, value: float) -> None:
        self.send(mavlink2.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32))

    def request(self, msg_id: int, hz: float) -> None:
        self.send(
            mavlink2.MAVLink_command_long_message(
                1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0
            )
        )

    def saw(self, fragment: str, since_ns: int = 0) -> bool:
        return any(fragment in text and t >= since_ns for t, text in self.texts)


async def wait_until(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        await asyncio.sleep(0.2)


async def fly_mission(port: int) -> None:
    """Arm, take off and fly a 40 m square at 15 m with mavsdk (imported here: the sitl extra)."""
    from mavsdk import System
    from mavsdk.mission import MissionItem, MissionPlan

    drone = System()
    await drone.connect(system_address=f"tcpout://127.0.0.1:{port}")
    async for state in drone.core.connection_state():
        if state.is_connected:
            break
    async for health in drone.telemetry.health():
        if health.is_global_position_ok and health.is_home_position_ok:
            break
    items = []
    for dn, de in ((40, 0), (40, 40), (0, 40), (0, 0)):
        lat, lon = offset_position(HOME[0], HOME[1], dn, de)
        items.append(
            MissionItem(
                lat, lon, 15.0, 3.0, True, math.nan, math.nan, MissionItem.CameraAction.NONE, math.nan,
                math.nan, 2.0, math.nan, math.nan, MissionItem.VehicleAction.NONE,
            )
        )  # fmt: skip
    await drone.mission.set_return_to_launch_after_mission(True)
    await drone.mission.upload_mission(MissionPlan(items))
    await drone.action.arm()
    await drone.mission.start_mission()
    async for progress in drone.mission.mission_progress():
        if progress.current == progress.total:
            break


def start_sitl(binary: str, workdir: Path) -> subprocess.Popen:
    """SITL in ``workdir`` with wiped parameters (-w) and our parm files as defaults."""
    defaults = f"{REPO / 'config/ardupilot.parm'},{REPO / 'tools/sitl/sitl-overrides.parm'}"
    home = ",".join(str(v) for v in HOME)
    cmd = [binary, "--model", "quad", "--speedup", "1", "-w", "-I0", "--defaults", defaults, "--home", home]
    with (workdir / "sitl.log").open("w") as log_file:
        return subprocess.Popen(cmd, cwd=workdir, stdout=log_file, stderr=subprocess.STDOUT)


async def run() -> dict:
    result: dict = {"ok": False}
    link = None
    monitor = Monitor("tcp:127.0.0.1:5763")
    rng = random.Random(1)
    try:
        await asyncio.sleep(2.0)
        cfg = FcConfig.model_validate(
            {
                "endpoint": "tcp:127.0.0.1:5760",
                "output": {"mode": "gps_input", "rate_hz": 10.0, "handover": {"blend_s": 5.0}},
            }
        )
        link = FcLink(cfg)
        await link.start()
        await wait_until(lambda: link.health().state == "connected", 30, "FC link up")
        await monitor.transport.open()
        for msg_id, hz in ((164, 10.0), (33, 10.0), (193, 2.0)):  # SIMSTATE, GLOBAL_POSITION_INT, EKF_STATUS_REPORT
            monitor.request(msg_id, hz)

        async def feed() -> None:
            while True:
                if monitor.truth is not None:
                    t_ns, lat, lon = monitor.truth
                    lat, lon = offset_position(lat, lon, rng.gauss(0, NOISE_M), rng.gauss(0, NOISE_M))
                    gpi_alt = HOME[2] + 15.0
                    link.submit(
                        PositionEstimate(
                            t_ns - LATENCY_NS,
                            lat,
                            lon,
                            gpi_alt,
                            (0.0, 0.0, 0.0),
                            (NOISE_M**2, 0, 0, NOISE_M**2),
                            1.0,
                            0.5,
                            0,
                            True,
                        )
                    )
                await asyncio.sleep(0.1)

        feeder = asyncio.create_task(feed(), name="sitl-feeder")
        await wait_until(lambda: monitor.saw("is using GPS"), 120, "EKF using GPS")
        mission = asyncio.create_task(fly_mission(5762), name="sitl-mission")
        await asyncio.sleep(25.0)  # airborne, on the first legs
        t_degrade = time.monotonic_ns()
        monitor.set_param("SIM_GPS1_ACC", 20.0)  # h_acc 20 m > hacc_engage_m
        await wait_until(lambda: link.engaged, 20, "PBVS engaged")
        await asyncio.sleep(cfg.output.handover.blend_s + 2.0)
        monitor.set_param("SIM_GPS1_ENABLE", 0)  # GNSS gone entirely
        t_judge = time.monotonic_ns()
        await asyncio.sleep(20.0)
        t_restore = time.monotonic_ns()
        monitor.set_param("SIM_GPS1_ENABLE", 1)
        monitor.set_param("SIM_GPS1_ACC", 0.3)
        await wait_until(lambda: not link.engaged, 60, "PBVS released")
        await asyncio.wait_for(mission, 180)
        feeder.cancel()
        degraded_err = [e for t, e in monitor.errors_m if t_judge <= t <= t_restore]
        degraded_flags = [f for t, f in monitor.ekf_flags if t_judge <= t <= t_restore]
        result.update(
            samples=len(degraded_err),
            max_err_m=max(degraded_err, default=math.nan),
            rms_err_m=math.sqrt(sum(e * e for e in degraded_err) / len(degraded_err)) if degraded_err else math.nan,
            flags_ok=bool(degraded_flags)
            and all(f & EKF_POS_HORIZ_ABS and not f & (EKF_GPS_GLITCHING | EKF_UNINITIALIZED) for f in degraded_flags),
            glitch_text=monitor.saw("Glitch", t_degrade),
            engaged_text=monitor.saw("PBVS engaged") or any(t.engaged for t in link.transitions),
            health=link.health().__repr__(),
        )
        result["ok"] = bool(
            result["samples"] > 10
            and result["max_err_m"] <= MAX_ERR_M
            and result["flags_ok"]
            and not result["glitch_text"]
        )
    except TimeoutError as exc:
        result["error"] = f"timed out waiting for {exc}"
    finally:
        if link is not None:
            await link.stop()
        monitor.transport.close()
        for task in asyncio.all_tasks() - {asyncio.current_task()}:
            task.cancel()
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--binary", required=True, help="ArduCopter SITL binary (e.g. build/sitl/bin/arducopter)")
    parser.add_argument("--keep", action="store_true", help="keep the working directory (logs, eeprom.bin)")
    args = parser.parse_args()
    bring_up_loopback()
    workdir = Path(tempfile.mkdtemp(prefix="pbvs-sitl-"))  # eeprom.bin and logs/ land here
    proc = start_sitl(args.binary, workdir)
    try:
        result = asyncio.run(run())
    finally:
        proc.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(10)
        if proc.poll() is None:
            proc.kill()
    result["workdir"] = str(workdir)
    if not args.keep and result.get("ok"):
        shutil.rmtree(workdir, ignore_errors=True)
    print(json.dumps(result))
    return 0 if result.get("ok") else 1


if __name__ == "__main__":
    sys.exit(main())

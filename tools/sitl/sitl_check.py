"""ArduCopter SITL acceptance run for pbvs-companion's FC link (run it inside its own netns).

Usage (what tests/sitl does): ``unshare -rn python tools/sitl/sitl_check.py --binary $ARDUPILOT_SITL``.

Inside a fresh network namespace (only ``lo``, brought up here) and a fresh working directory it:

1. starts SITL with ``-w`` and, as defaults, ArduPilot's own ``copter.parm`` (from the user's
   ArduPilot tree), the shipped ``ardupilot-gps_input.parm`` (whole) and the SITL-only wiring in
   ``tools/sitl/sitl-overrides.parm``;
2. checks that every parameter named in the two parm files exists on this firmware;
3. runs FcLink (gps_input, GPS2 + GPS_PRIMARY handover) on tcp:5760, fed with SITL's truth
   (SIM_STATE position and velocity) plus 0.5 m Gaussian position noise (the estimator itself is
   tested elsewhere: this run tests that the EKF *accepts* what the link sends);
4. waits for "EKF3 IMU0 is using GPS", flies a square mission with mavsdk (tcp:5762);
5. degrades GNSS with SIM_GPS1_ACC (h_acc) and then SIM_GPS1_ENABLE=0, restores it;
6. checks EKF_STATUS_REPORT flags and test ratios and STATUSTEXT on a monitor link (tcp:5763):
   the EKF must keep an absolute horizontal position (not constant-position mode), report no GPS
   glitch, and GLOBAL_POSITION_INT must stay within 2 m of SIMSTATE while GNSS is degraded
   (GLOBAL_POSITION_INT alone is no proof: it echoes GPS_INPUT even when rejected, hence the
   flags).

Prints one JSON line with the figures; exit status 0 only if every check passed.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import fcntl
import json
import math
import os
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

from pbvs_companion.clock import NS_PER_S  # noqa: E402
from pbvs_companion.config.fc import FcConfig  # noqa: E402
from pbvs_companion.fc import FcLink  # noqa: E402
from pbvs_companion.fc.codec import MavCodec, mavlink2  # noqa: E402
from pbvs_companion.fc.encoders import GeoOrigin, ned_from_origin, offset_position  # noqa: E402
from pbvs_companion.fc.paramfile import load_param_file, shipped_param_path  # noqa: E402
from pbvs_companion.fc.transport import ByteTransport, parse_endpoint  # noqa: E402
from pbvs_companion.messages import PositionEstimate  # noqa: E402

HOME = (-35.363261, 149.165230, 584.0, 353.0)
OVERRIDES = REPO / "tools/sitl/sitl-overrides.parm"
PARM_FILES = (shipped_param_path("ardupilot", "gps_input"), OVERRIDES)
# EKF_STATUS_REPORT flags (ESTIMATOR_STATUS_FLAGS)
EKF_POS_HORIZ_ABS = 16
EKF_CONST_POS_MODE = 128
EKF_UNINITIALIZED = 1024
EKF_GPS_GLITCHING = 32768
BAD_TEXTS = ("Glitch", "EKF variance", "EKF failsafe", "stopped aiding", "lane switch", "GPS lost", "Position estimate")
MAX_ERR_M = 2.0
NOISE_M = 0.5
SQUARE_M = 50.0
ALT_M = 15.0
SPEED_M_S = 3.0


def bring_up_loopback() -> None:
    """``ip link set lo up`` without iproute2 (SIOCGIFFLAGS / SIOCSIFFLAGS)."""
    siocgifflags, siocsifflags, iff_up = 0x8913, 0x8914, 0x1
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        ifreq = struct.pack("16sH14s", b"lo", 0, b"\x00" * 14)
        flags = struct.unpack("16sH14s", fcntl.ioctl(s.fileno(), siocgifflags, ifreq))[1]
        fcntl.ioctl(s.fileno(), siocsifflags, struct.pack("16sH14s", b"lo", flags | iff_up, b"\x00" * 14))


def parm_names(path: Path) -> list[str]:
    """Parameter names in a MAVProxy-style parm file (``NAME VALUE  # comment``)."""
    return [spec.name for spec in load_param_file(path)]


def ardupilot_defaults(binary: str) -> Path | None:
    """ArduPilot's own copter.parm (what sim_vehicle.py loads): $ARDUPILOT_SITL_DEFAULTS or the tree."""
    env = os.environ.get("ARDUPILOT_SITL_DEFAULTS")
    if env:
        return Path(env)
    # <tree>/build/sitl/bin/arducopter -> <tree>/Tools/autotest/default_params/copter.parm
    parents = Path(binary).resolve().parents
    if len(parents) < 4:
        return None
    candidate = parents[3] / "Tools/autotest/default_params/copter.parm"
    return candidate if candidate.is_file() else None


class Monitor:
    """A plain MAVLink connection recording SITL truth, the EKF's output, its flags and STATUSTEXT."""

    def __init__(self, endpoint: str) -> None:
        self.codec = MavCodec(254, 190)
        self.transport = ByteTransport(parse_endpoint(endpoint), self._on_bytes)
        self.truth: tuple[int, float, float] | None = None  # SIMSTATE: t_ns, lat, lon
        self.sim_state: tuple[int, float, float, float, float, float, float] | None = None
        self.errors_m: list[tuple[int, float]] = []
        self.ekf: list[tuple[int, int, float]] = []  # t_ns, flags, pos_horiz test ratio
        self.texts: list[tuple[int, str]] = []
        self.params: dict[str, float] = {}

    def _on_bytes(self, data: bytes) -> None:
        now = time.monotonic_ns()
        for m in self.codec.feed(data):
            t = m.get_type()
            if t == "SIMSTATE":
                self.truth = (now, m.lat * 1e-7, m.lng * 1e-7)
            elif t == "SIM_STATE":
                self.sim_state = (now, m.lat_int * 1e-7, m.lon_int * 1e-7, m.alt, m.vn, m.ve, m.vd)
            elif t == "GLOBAL_POSITION_INT":
                if self.truth is not None and now - self.truth[0] < 150_000_000 and (m.lat or m.lon):
                    n, e, _ = ned_from_origin(m.lat * 1e-7, m.lon * 1e-7, 0.0, GeoOrigin(*self.truth[1:], 0.0))
                    self.errors_m.append((now, math.hypot(n, e)))
            elif t == "EKF_STATUS_REPORT":
                self.ekf.append((now, m.flags, m.pos_horiz_variance))
            elif t == "STATUSTEXT":
                self.texts.append((now, m.text))
                print(f"{time.strftime('%H:%M:%S')} SITL: {m.text}", file=sys.stderr)
            elif t == "PARAM_VALUE":
                self.params[m.param_id] = m.param_value

    def send(self, msg: object) -> None:
        self.transport.write(self.codec.encode(msg))  # type: ignore[arg-type]

    def set_param(self, name: str, value: float) -> None:
        print(f"{time.strftime('%H:%M:%S')} harness: {name}={value:g}", file=sys.stderr)
        self.send(mavlink2.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32))

    def request_param(self, name: str) -> None:
        self.send(mavlink2.MAVLink_param_request_read_message(1, 1, name.encode(), -1))

    def request(self, msg_id: int, hz: float) -> None:
        self.send(
            mavlink2.MAVLink_command_long_message(
                1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0
            )
        )

    def saw(self, fragment: str, since_ns: int = 0) -> bool:
        return any(fragment in text and t >= since_ns for t, text in self.texts)

    def bad_texts(self, since_ns: int) -> list[str]:
        low = [b.lower() for b in BAD_TEXTS]
        return [text for t_ns, text in self.texts if t_ns >= since_ns and any(b in text.lower() for b in low)]


async def wait_until(cond, timeout_s: float, what: str, action=None, every_s: float = 2.0) -> None:
    """Poll ``cond`` until true; ``action`` (if any) is repeated every ``every_s`` meanwhile."""
    deadline = time.monotonic() + timeout_s
    next_action = 0.0
    while not cond():
        now = time.monotonic()
        if now > deadline:
            raise TimeoutError(what)
        if action is not None and now >= next_action:
            action()
            next_action = now + every_s
        await asyncio.sleep(0.2)


async def check_params(monitor: Monitor, names: list[str]) -> list[str]:
    """Names (from our parm files) that this firmware does not have."""
    for _ in range(3):
        for name in names:
            if name not in monitor.params:
                monitor.request_param(name)
                await asyncio.sleep(0.02)
        await asyncio.sleep(1.0)
    return [n for n in names if n not in monitor.params]


def mission_items(mission_raw) -> list:
    """Home placeholder, take-off to ALT_M, speed, a SQUARE_M square, return to launch."""
    frame = mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT

    def item(seq, command, x=0, y=0, z=0.0, p1=0.0, p2=0.0):
        return mission_raw.MissionItem(seq, frame, command, int(seq == 0), 1, p1, p2, 0.0, 0.0, x, y, z, 0)

    items = [
        item(0, mavlink2.MAV_CMD_NAV_WAYPOINT, round(HOME[0] * 1e7), round(HOME[1] * 1e7), 0.0),  # = home
        item(1, mavlink2.MAV_CMD_NAV_TAKEOFF, z=ALT_M),
        item(2, mavlink2.MAV_CMD_DO_CHANGE_SPEED, p1=1.0, p2=SPEED_M_S),
    ]
    for dn, de in ((SQUARE_M, 0), (SQUARE_M, SQUARE_M), (0, SQUARE_M), (0, 0)):
        lat, lon = offset_position(HOME[0], HOME[1], dn, de)
        items.append(item(len(items), mavlink2.MAV_CMD_NAV_WAYPOINT, round(lat * 1e7), round(lon * 1e7), ALT_M))
    items.append(item(len(items), mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    return items


async def fly_mission(port: int, armed_event: asyncio.Event) -> None:
    """Upload the mission, arm, start it (AUTO_OPTIONS=3), wait for the last item (mavsdk>=4)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins import mission_raw
    from mavsdk.asyncio.plugins.action import ActionAsync

    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=30.0)
        if system is None:
            raise TimeoutError(f"mavsdk: no autopilot on tcp:{port}")
        mission = mission_raw.MissionRawAsync(system)
        action = ActionAsync(system)
        items = mission_items(mission_raw)
        await mission.upload_mission(items)
        # Arm first (in the boot mode), then AUTO: mavsdk switches an ArduCopter in AUTO to BRAKE
        # before arming, and BRAKE is not armable. AUTO_OPTIONS bit 1 lets AUTO take off at once.
        deadline = time.monotonic() + 90.0
        while True:
            try:
                await action.arm()
                break
            except Exception as exc:  # pre-arm checks still failing: retry
                if time.monotonic() > deadline:
                    raise TimeoutError(f"arming ({exc})") from exc
                await asyncio.sleep(2.0)
        deadline = time.monotonic() + 30.0
        while True:  # AUTO "requires position" until the AHRS's primary core has one
            try:
                await mission.start_mission()
                break
            except Exception as exc:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"starting the mission ({exc})") from exc
                await asyncio.sleep(1.0)
        print(f"{time.strftime('%H:%M:%S')} harness: armed, mission started", file=sys.stderr)
        armed_event.set()
        while True:
            progress = await mission.mission_progress()
            if progress.current >= len(items) - 1:
                break
            await asyncio.sleep(1.0)


def start_sitl(
    binary: str, workdir: Path, defaults: list[Path], home=HOME, extra_args: tuple[str, ...] = ()
) -> subprocess.Popen:
    """SITL in ``workdir`` with wiped parameters (-w) and the parm files as defaults."""
    cmd = [binary, "--model", "quad", "--speedup", "1", "-w", "-I0", *extra_args]
    cmd += ["--defaults", ",".join(str(p) for p in defaults), "--home", ",".join(str(v) for v in home)]
    with (workdir / "sitl.log").open("w") as log_file:
        return subprocess.Popen(cmd, cwd=workdir, stdout=log_file, stderr=subprocess.STDOUT)


def stop_sitl(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Terminate the autopilot; kill it if it has not exited after ``timeout_s``."""
    proc.terminate()
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout_s)
    if proc.poll() is None:
        proc.kill()
        proc.wait(5)


def ardupilot_workdir(binary: str, prefix: str) -> tuple[Path, Path] | None:
    """ArduPilot's copter.parm and a new working directory, with the loopback up; None after
    printing the JSON error line when copter.parm is not found."""
    if not os.access(binary, os.X_OK):
        print(json.dumps({"ok": False, "error": f"{binary}: not an executable ArduCopter SITL binary"}))
        return None
    base = ardupilot_defaults(binary)
    if base is None:
        print(json.dumps({"ok": False, "error": "ArduPilot's copter.parm not found: set ARDUPILOT_SITL_DEFAULTS"}))
        return None
    bring_up_loopback()
    return base, Path(tempfile.mkdtemp(prefix=prefix))


def with_sitl(binary: str, workdir: Path, defaults: list[Path], drive, **start_args) -> dict:
    """``drive()``'s result dict, run while SITL (:func:`start_sitl` with ``start_args``) is up."""
    proc = start_sitl(binary, workdir, defaults, **start_args)
    try:
        return drive()
    finally:
        stop_sitl(proc)


def reported(step) -> dict:
    """``step(result)`` on a new result dict, what goes wrong in it turned into the dict's
    ``error``: the caller prints the JSON line whatever happens, never a bare traceback."""
    result: dict = {"ok": False}
    try:
        step(result)
    except TimeoutError as exc:
        result["error"] = f"timed out waiting for {exc}"
    except Exception as exc:
        result["error"] = f"{type(exc).__name__}: {exc}"
    return result


def print_result(result: dict, workdir: Path, keep: bool) -> int:
    """Print the run's JSON line (with its working directory, removed after a good run unless
    ``keep``); the exit status."""
    result["workdir"] = str(workdir)
    if not keep and result.get("ok"):
        shutil.rmtree(workdir, ignore_errors=True)
    print(json.dumps(result))
    return 0 if result.get("ok") else 1


def _window(samples: list, t0: int, t1: int) -> list:
    return [s for s in samples if t0 <= s[0] <= t1]


def _fc_config(control: bool) -> FcConfig:
    return FcConfig.model_validate(
        {
            "endpoint": "tcp:127.0.0.1:5760",
            "output": {
                "mode": "gps_input",
                "rate_hz": 10.0,
                "handover": {"blend_s": 5.0, "switch": "none" if control else "auto"},
            },
        }
    )


async def _feed(link: FcLink, monitor: Monitor, rng: random.Random) -> None:
    """PBVS stand-in: SITL's own position with NOISE_M of noise per axis, every 50 ms."""
    while True:
        if monitor.sim_state is not None:
            t_ns, lat, lon, alt, vn, ve, vd = monitor.sim_state
            lat, lon = offset_position(lat, lon, rng.gauss(0, NOISE_M), rng.gauss(0, NOISE_M))
            link.submit(
                PositionEstimate(t_ns, lat, lon, alt, (vn, ve, vd), (NOISE_M**2, 0, 0, NOISE_M**2), 1.0, 0.3, 0, True)
            )
        await asyncio.sleep(0.05)


async def _degrade_and_restore(link: FcLink, monitor: Monitor, blend_s: float, result: dict) -> dict[str, int]:
    """Airborne: degrade GNSS, take it away, give it back; the moments of each step (monotonic ns)."""
    t: dict[str, int] = {}
    await asyncio.sleep(25.0)  # airborne, on the first legs
    t["degrade"] = time.monotonic_ns()
    monitor.set_param("SIM_GPS1_ACC", 20.0)  # h_acc 20 m > hacc_engage_m
    await wait_until(lambda: link.engaged, 20, "PBVS engaged")
    t["engaged"] = time.monotonic_ns()
    await asyncio.sleep(blend_s + 2.0)
    monitor.set_param("SIM_GPS1_ENABLE", 0)  # GNSS gone entirely
    t["judge"] = time.monotonic_ns()
    await asyncio.sleep(10.0)
    monitor.params.pop("GPS_PRIMARY", None)
    monitor.request_param("GPS_PRIMARY")  # which GPS the EKF is on while GNSS is gone
    await asyncio.sleep(10.0)
    # Read now: the release later broadcasts GPS_PRIMARY=0 into the same dict.
    result["gps_primary_degraded"] = monitor.params.get("GPS_PRIMARY")
    t["restore"] = time.monotonic_ns()
    monitor.set_param("SIM_GPS1_ENABLE", 1)
    monitor.set_param("SIM_GPS1_ACC", 0.3)
    await wait_until(lambda: not link.engaged, 60, "PBVS released")
    t["released"] = time.monotonic_ns()
    await wait_until(lambda: link.health().handover == "normal", 30, "handover back to GPS1")
    await asyncio.sleep(5.0)
    t["end"] = time.monotonic_ns()
    return t


def _judge(result: dict, link: FcLink, monitor: Monitor, t: dict[str, int], control: bool) -> None:
    """The run's figures into ``result``, and ``ok`` from the acceptance criteria."""

    def errs(t0: int, t1: int) -> list[float]:
        return [e for _, e in _window(monitor.errors_m, t0, t1)]

    def flags_ok(t0: int, t1: int) -> bool:
        bad = EKF_CONST_POS_MODE | EKF_GPS_GLITCHING | EKF_UNINITIALIZED
        window = _window(monitor.ekf, t0, t1)
        return bool(window) and all(f & EKF_POS_HORIZ_ABS and not f & bad for _, f, _ in window)

    degraded_err = errs(t["judge"], t["restore"])
    engaged_err = errs(t["engaged"], t["released"])
    result.update(
        samples=len(degraded_err),
        max_err_m=max(degraded_err, default=math.nan),
        rms_err_m=math.sqrt(sum(e * e for e in degraded_err) / len(degraded_err)) if degraded_err else math.nan,
        engaged_samples=len(engaged_err),
        engaged_max_err_m=max(engaged_err, default=math.nan),
        whole_run_max_err_m=max(errs(t["gps"], t["end"]), default=math.nan),
        ekf_reports=len(_window(monitor.ekf, t["judge"], t["restore"])),
        flags_ok=flags_ok(t["judge"], t["restore"]),
        flags_ok_whole_run=flags_ok(t["degrade"], t["end"]),
        max_pos_test_ratio=max((r for _, _, r in _window(monitor.ekf, t["judge"], t["restore"])), default=math.nan),
        bad_texts=monitor.bad_texts(t["degrade"]),
        glitch_text=monitor.saw("Glitch", t["degrade"]),
        engaged_text=monitor.saw("PBVS engaged", t["degrade"]),
        released_text=monitor.saw("PBVS released", t["degrade"]) or monitor.saw("PBVS disengaged", t["degrade"]),
        engage_after_s=(t["engaged"] - t["degrade"]) / NS_PER_S,
        release_after_s=(t["released"] - t["restore"]) / NS_PER_S,
        transitions=[tr.text() for tr in link.transitions],
        health=repr(link.health()),
        link_last_bad_reason=link.codec.last_bad_reason,
    )
    result["ok"] = bool(
        not result["params_missing"]
        and (control or result["gps_primary_degraded"] == 1)
        and result["samples"] > 10
        and result["max_err_m"] <= MAX_ERR_M
        and result["flags_ok"]
        and result["max_pos_test_ratio"] < 1.0
        and not result["bad_texts"]
    )


async def run(control: bool = False) -> dict:
    """The acceptance run; ``control`` keeps GPS_PRIMARY on GPS1 (switch "none"), so the checks must fail."""
    result: dict = {"ok": False, "control": control}
    link = None
    monitor = Monitor("tcp:127.0.0.1:5763")
    tasks: list[asyncio.Task] = []
    try:
        await asyncio.sleep(2.0)
        cfg = _fc_config(control)
        link = FcLink(cfg)
        await link.start()
        await wait_until(lambda: link.health().up, 30, "FC link up")
        await monitor.transport.open()
        # SIMSTATE, SIM_STATE, GLOBAL_POSITION_INT, EKF_STATUS_REPORT
        for msg_id, hz in ((164, 10.0), (108, 20.0), (33, 10.0), (193, 5.0)):
            monitor.request(msg_id, hz)
        names = sorted({n for p in PARM_FILES for n in parm_names(p)})
        result["params_missing"] = await check_params(monitor, names)
        result["params_checked"] = len(names)
        tasks.append(asyncio.create_task(_feed(link, monitor, random.Random(1)), name="sitl-feeder"))
        await wait_until(lambda: monitor.saw("EKF3 IMU0 is using GPS"), 120, "EKF using GPS")
        await wait_until(lambda: bool(monitor.ekf) and monitor.ekf[-1][1] & EKF_POS_HORIZ_ABS, 30, "EKF position")
        t_gps = time.monotonic_ns()
        armed = asyncio.Event()
        mission = asyncio.create_task(fly_mission(5762, armed), name="sitl-mission")
        tasks.append(mission)
        await wait_until(lambda: armed.is_set() or mission.done(), 120, "armed")
        if mission.done():
            mission.result()  # raises the mission's error
        times = {"gps": t_gps, **await _degrade_and_restore(link, monitor, cfg.output.handover.blend_s, result)}
        _judge(result, link, monitor, times, control)
        if not control:  # the control run lands in an EKF failsafe: its mission never ends
            try:
                await asyncio.wait_for(mission, 180)
                result["mission_done"] = True
            except TimeoutError:
                result.update(ok=False, mission_done=False)
    except TimeoutError as exc:
        result["error"] = f"timed out waiting for {exc}"
    except Exception as exc:  # report, never a bare traceback in place of the JSON line
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        result.setdefault("texts", [t for _, t in monitor.texts][-40:])
        if link is not None:
            await link.stop()
        monitor.transport.close()
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(BaseException):
                await task
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--binary", required=True, help="ArduCopter SITL binary (e.g. build/sitl/bin/arducopter)")
    parser.add_argument("--keep", action="store_true", help="keep the working directory (logs, eeprom.bin)")
    parser.add_argument("--control", action="store_true", help="negative control: never switch GPS_PRIMARY")
    args = parser.parse_args()
    prepared = ardupilot_workdir(args.binary, "pbvs-sitl-")  # eeprom.bin and logs/ land here
    if prepared is None:
        return 2
    base, workdir = prepared
    result = with_sitl(args.binary, workdir, [base, *PARM_FILES], lambda: asyncio.run(run(args.control)))
    return print_result(result, workdir, args.keep)


if __name__ == "__main__":
    sys.exit(main())

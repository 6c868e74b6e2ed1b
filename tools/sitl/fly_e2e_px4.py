"""Fly the user's whole chain against PX4 SITL with SIH: shipped parameters, the daemon, arm, lose GNSS, get it back.

Usage (what tests/sitl/test_sitl_end_to_end_px4.py does), inside its own network namespace:
``unshare -rn python tools/sitl/fly_e2e_px4.py --binary $PX4_SITL --mode vision_position``.

1. PX4 (``$PX4_SITL``, a ``px4_sitl_sihlocal`` build's ``bin/px4``) starts in a fresh directory
   with an empty ``rootfs/``, the SIH quadrotor (``PX4_SIM_MODEL=sihsim_quadx``) at paper-field's
   start point on the ground, nose toward the board (PX4_HOME_LAT/LON/ALT/YAW).
2. The shipped file for the mode (``pbvs_companion/fc/params/px4-<mode>.params``) is loaded
   *whole* as QGroundControl's "Load from file" does (PARAM_SET per line with the file's type,
   PX4's integers bytewise), plus one SITL-only line, ``SYS_FAILURE_EN 1`` (failure injection;
   the startup script needs it at boot). Then PX4 is restarted on the same rootfs (the reboot the
   file asks for) and every line is read back.
3. The daemon runs as the user runs it: ``pbvs-companion sim --scenario paper-field --realtime
   --fc-endpoint udpin:127.0.0.1:14540 --truth-from-fc --fc-output-mode <mode>`` (PX4's onboard
   link).
4. A ground station on udpin:127.0.0.1:14550 (PX4's GCS link) arms (the arming checks at their
   defaults: nothing is changed but the file and SYS_FAILURE_EN), takes off to 5 m with
   MAV_CMD_NAV_TAKEOFF and holds at the start point, 8 m from the board; it records
   HIL_STATE_QUATERNION (SIH's ground truth), GLOBAL_POSITION_INT (EKF2), ESTIMATOR_STATUS,
   HEARTBEAT, GPS_RAW_INT and STATUSTEXT.
5. Once PBVS has been locked for ``--settle`` s, GNSS is switched off with PX4's own failure
   injection (MAV_CMD_INJECT_FAILURE, as ``failure gps off``) for ``--outage`` s, then back on
   (``failure gps ok``); the run ends after the daemon has released and a few seconds of GNSS
   flight.

Prints one JSON line with the figures (docs/sitl.md); exit status 0 only if every target was met.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import math
import os
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fly_e2e import SCENARIO, _home  # noqa: E402
from harness import SitlStation, ekf_errors, finish_sim, report, start_sim  # noqa: E402
from sitl_check import bring_up_loopback, stop_sitl, wait_until  # noqa: E402

from pbvs_companion.clock import NS_PER_S  # noqa: E402
from pbvs_companion.fc.codec import mavlink2  # noqa: E402
from pbvs_companion.fc.paramfile import shipped_param_path, shipped_params, values_equal  # noqa: E402
from pbvs_companion.fc.paramread import param_value  # noqa: E402
from pbvs_companion.reconnect import cancel_and_await  # noqa: E402

GCS_ENDPOINT = "udpin:127.0.0.1:14550"
ONBOARD_ENDPOINT = "udpin:127.0.0.1:14540"
TAKEOFF_M = 5.0
# SITL-only: failure injection (the failure_injection_manager starts at boot only with it set)
SITL_ONLY = {"SYS_FAILURE_EN": (1.0, mavlink2.MAV_PARAM_TYPE_INT32)}
EKF_POS_HORIZ_ABS = 16
EKF_CONST_POS_MODE = 128
# PX4 STATUSTEXT fragments that mean a failsafe or a lost position (lower case)
FAILSAFE_TEXTS = ("failsafe", "navigation failure", "position estimate", "landing", "return", "no global position")
MEAN_ERR_MAX_M = 1.0
MAX_ERR_MAX_M = 2.0
ABS_FRACTION_MIN = 0.95
STEP_MAX_M = 0.5
RELEASE_SLACK_S = 1.5
RELEASE_DWELL_S = 5.0  # fc.gnss.release_dwell_s default
_INT_TYPES = {6: mavlink2.MAV_PARAM_TYPE_INT32, 9: mavlink2.MAV_PARAM_TYPE_REAL32}


def _px4_mode(custom_mode: int) -> tuple[int, int]:
    """PX4's (main mode, sub mode) from HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


class Px4Station(SitlStation):
    """A ground station on PX4's GCS link (udpin 14550): commands, parameters and the records."""

    EKF_STATUS = "ESTIMATOR_STATUS"

    def __init__(self) -> None:
        super().__init__(GCS_ENDPOINT, 255)
        self.params: dict[str, tuple[float, int]] = {}
        self.param_errors: dict[str, int] = {}
        self.acks: list[tuple[int, int, int]] = []
        self.truth_count = 0

    def _truth(self, now: int, msg_type: str, msg) -> bool:
        if msg_type != "HIL_STATE_QUATERNION" or not (msg.lat or msg.lon):
            return False
        self.truth = (now, msg.lat * 1e-7, msg.lon * 1e-7)
        self.truth_count += 1
        return True

    def _from_autopilot(self, heartbeat) -> bool:
        return heartbeat.autopilot == mavlink2.MAV_AUTOPILOT_PX4

    def _other(self, now: int, msg_type: str, msg) -> None:
        if msg_type == "PARAM_VALUE":
            self.params[msg.param_id] = (param_value(msg, "px4"), msg.param_type)
        elif msg_type == "PARAM_ERROR":
            self.param_errors[msg.param_id] = msg.error
        elif msg_type == "COMMAND_ACK":
            self.acks.append((now, msg.command, msg.result))

    async def open(self) -> None:
        await self.transport.open()

    def set_param(self, name: str, value: float, param_type: int) -> None:
        """PARAM_SET as QGC sends it to PX4: an integer's int32 bytes in the float field."""
        wire = value
        if param_type != mavlink2.MAV_PARAM_TYPE_REAL32:
            wire = struct.unpack("<f", struct.pack("<i", round(value)))[0]
        self.send(mavlink2.MAVLink_param_set_message(1, 1, name.encode(), wire, param_type))

    async def read_params(self, names: list[str], rounds: int = 3) -> None:
        for _ in range(rounds):
            todo = [n for n in names if n not in self.params and n not in self.param_errors]
            if not todo:
                return
            for name in todo:
                self.send(mavlink2.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
                await asyncio.sleep(0.02)
            await asyncio.sleep(1.0)


def _file_lines(mode: str) -> list[tuple[str, float, int]]:
    """(name, value, MAV_PARAM_TYPE) of every line of the shipped QGC file, as QGC reads it."""
    out = []
    for raw in shipped_param_path("px4", mode).read_text().splitlines():
        fields = raw.strip().split("\t")
        if raw.startswith("#") or len(fields) != 5:
            continue
        out.append((fields[2], float(fields[3]), _INT_TYPES[int(fields[4])]))
    return out


def start_px4(binary: str, workdir: Path, log_name: str) -> subprocess.Popen:
    """PX4 SIH in ``workdir`` (rootfs/ kept across restarts: it holds the parameters)."""
    build = Path(binary).resolve().parents[1]
    lat, lon, alt, yaw_deg = _home()
    env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim")
    env.update(PX4_HOME_LAT=f"{lat:.7f}", PX4_HOME_LON=f"{lon:.7f}", PX4_HOME_ALT=f"{alt:.2f}")
    env["PX4_HOME_YAW"] = f"{math.remainder(math.radians(yaw_deg), 2 * math.pi):.4f}"
    (workdir / "rootfs").mkdir(exist_ok=True)
    cmd = [binary, "-d", "-w", str(workdir / "rootfs"), str(build / "etc")]
    with (workdir / log_name).open("w") as log_file:
        return subprocess.Popen(cmd, cwd=workdir, env=env, stdout=log_file, stderr=subprocess.STDOUT)


def stop_px4(proc: subprocess.Popen) -> None:
    stop_sitl(proc, timeout_s=15.0)


async def _load_file(mode: str) -> dict:
    """First boot: the shipped file loaded whole over PARAM_SET, plus the SITL-only lines."""
    gcs = Px4Station()
    await gcs.open()
    beat = asyncio.create_task(gcs.heartbeats(), name="px4-load-hb")
    try:
        await wait_until(lambda: gcs.heard, 60, "PX4 HEARTBEAT")
        lines = _file_lines(mode) + [(n, v, t) for n, (v, t) in SITL_ONLY.items()]
        for _ in range(3):
            for name, value, ptype in lines:
                got = gcs.params.get(name)
                if name not in gcs.param_errors and (got is None or not values_equal(got[0], value)):
                    gcs.set_param(name, value, ptype)
                    await asyncio.sleep(0.05)
            await asyncio.sleep(1.5)
        return {"load_rejected": sorted(gcs.param_errors)}
    finally:
        beat.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await beat
        await asyncio.sleep(1.0)  # PX4 saves the parameters asynchronously
        gcs.transport.close()


def _check_params(gcs: Px4Station, mode: str, result: dict) -> None:
    """Every line of the file read back after the reboot: exists, as written, of the file's type."""
    specs = shipped_params("px4", mode)
    types = {name: ptype for name, _, ptype in _file_lines(mode)}
    result["params_checked"] = len(specs)
    absent = [s for s in specs if s.name not in gcs.params]
    # A [wiring] serial-port line on a board without that port (the posix SITL has no TELEM2)
    result["params_absent_wiring"] = [s.name for s in absent if s.kind == "wiring"]
    result["params_missing"] = [s.name for s in absent if s.kind != "wiring"]
    result["params_differ"] = {
        s.name: gcs.params[s.name][0]
        for s in specs
        if s.name in gcs.params and not values_equal(gcs.params[s.name][0], s.value)
    }
    result["params_type_differ"] = {
        s.name: gcs.params[s.name][1] for s in specs if s.name in gcs.params and gcs.params[s.name][1] != types[s.name]
    }


def _inject_gps(gcs: Px4Station, off: bool) -> None:
    """``failure gps off`` / ``failure gps ok`` over MAVLink (MAV_CMD_INJECT_FAILURE, every instance)."""
    kind = mavlink2.FAILURE_TYPE_OFF if off else mavlink2.FAILURE_TYPE_OK
    print(f"{time.strftime('%H:%M:%S')} harness: failure gps {'off' if off else 'ok'}", file=sys.stderr)
    gcs.command(mavlink2.MAV_CMD_INJECT_FAILURE, mavlink2.FAILURE_UNIT_SENSOR_GPS, kind, 0)


async def _fly(args: argparse.Namespace, workdir: Path, result: dict) -> None:
    gcs = Px4Station()
    tasks: list[asyncio.Task] = []
    sim = None
    try:
        await gcs.open()
        tasks.append(asyncio.create_task(gcs.heartbeats(), name="px4-e2e-hb"))
        await wait_until(lambda: gcs.heard, 60, "PX4 HEARTBEAT")
        t0 = time.monotonic_ns()
        scenario = ["--config", args.scenario_file] if args.scenario_file else ["--scenario", SCENARIO]
        sim_args = [*scenario, "--realtime", "--fc-endpoint", ONBOARD_ENDPOINT, "--truth-from-fc"]
        sim_args += ["--fc-output-mode", args.mode, *(["--record", str(workdir / "sim.rec")] if args.record else [])]
        sim = await start_sim(sim_args, args.duration, workdir, result)
        for msg_id, hz in ((115, 25.0), (33, 25.0), (230, 5.0), (24, 5.0)):  # truth, EKF, its status, GNSS
            gcs.stream(msg_id, hz)
        await gcs.read_params([s.name for s in shipped_params("px4", args.mode)] + list(SITL_ONLY))
        _check_params(gcs, args.mode, result)
        await _arm_and_take_off(gcs, result, t0)
        # Nothing on PX4 shows that a VPE/AGP is fused before GNSS goes: allow the lock time seen in
        # the ArduPilot runs (6-10 s), then the settle time.
        await asyncio.sleep(15.0 + args.settle)
        t_off = time.monotonic_ns()
        _inject_gps(gcs, off=True)
        await asyncio.sleep(args.outage)
        t_on = time.monotonic_ns()
        _inject_gps(gcs, off=False)
        await wait_until(lambda: gcs.first_text("PBVS released", t_on) is not None, 60, "PBVS released")
        t_released = gcs.first_text("PBVS released", t_on)
        await asyncio.sleep(8.0)  # GNSS flight after it
        t_end = time.monotonic_ns()
        result["failure_acks"] = [(c, r) for t, c, r in gcs.acks if c == mavlink2.MAV_CMD_INJECT_FAILURE]
        result.update(_figures(gcs, (t0, t_off, t_on, t_released, t_end)))
    except TimeoutError as exc:
        result["error"] = f"timed out waiting for {exc}"
    except Exception as exc:  # report, never a bare traceback in place of the JSON line
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        result["texts"] = [t for _, t in gcs.texts][-60:]
        result["truth_messages"] = gcs.truth_count
        await cancel_and_await(tasks)
        if sim is not None:
            await finish_sim(sim, args.duration + 60, workdir, result)
        gcs.transport.close()


async def _arm_and_take_off(gcs: Px4Station, result: dict, t0: int) -> None:
    def arm() -> None:
        gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    # Ready as a pilot sees it: EKF2 has an absolute position from GNSS (then the first attempt counts)
    await wait_until(lambda: bool(gcs.ekf) and bool(gcs.ekf[-1][1] & EKF_POS_HORIZ_ABS), 120, "EKF2 on GNSS")
    await asyncio.sleep(2.0)
    t_try = time.monotonic_ns()
    await wait_until(lambda: gcs.armed, 120, "armed", arm, every_s=3.0)
    result["armed_after_s"] = (time.monotonic_ns() - t_try) / NS_PER_S
    result["boot_to_armed_s"] = (time.monotonic_ns() - t0) / NS_PER_S
    result["prearm_texts_before_ready"] = sorted({t for t in gcs.texts_since(t0) if "Preflight" in t or "denied" in t})
    result["prearm_texts"] = sorted({t for t in gcs.texts_since(t_try) if "Preflight" in t or "denied" in t})
    _, _, alt, _ = _home()

    def takeoff() -> None:
        gcs.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt + TAKEOFF_M)

    await wait_until(lambda: gcs.relative_alt_m > TAKEOFF_M - 0.5, 60, "take-off", takeoff, every_s=5.0)
    await wait_until(lambda: _px4_mode(gcs.mode) == (4, 3), 30, "AUTO.LOITER after take-off")
    result["hold_mode"] = gcs.mode


def _max_step(samples, t0: int, t1: int) -> float:
    """Largest change of the EKF's error between consecutive samples in [t0, t1] (a jump)."""
    errs = ekf_errors(samples, t0, t1)
    return max((math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in itertools.pairwise(errs)), default=math.nan)


def _figures(gcs: Px4Station, times: tuple[int, ...]) -> dict:
    t0, t_off, t_on, t_released, t_end = times
    out: dict = {}
    radial = [math.hypot(n, e) for _, n, e in ekf_errors(gcs.samples, t_off, t_on)]
    out["outage_samples"] = len(radial)
    out["outage_mean_err_m"] = statistics.fmean(radial) if radial else math.nan
    out["outage_max_err_m"] = max(radial, default=math.nan)
    before = [math.hypot(n, e) for _, n, e in ekf_errors(gcs.samples, t_off - 10 * NS_PER_S, t_off)]
    out["before_outage_mean_err_m"] = statistics.fmean(before) if before else math.nan
    flags = [f for t, f in gcs.ekf if t_off <= t <= t_on]
    out["ekf_reports"] = len(flags)
    good = [bool(f & EKF_POS_HORIZ_ABS) and not f & EKF_CONST_POS_MODE for f in flags]
    out["abs_fraction"] = sum(good) / max(1, len(flags))
    modes = [(m, armed) for t, m, armed in gcs.modes if t_off <= t <= t_end]
    out["modes_seen"] = sorted({f"{_px4_mode(m)[0]}.{_px4_mode(m)[1]}" for m, _ in modes})
    out["mode_kept_armed"] = bool(modes) and all(m == gcs.modes[-1][1] and armed for m, armed in modes)
    lowered = [(t, text) for t, text in gcs.texts if t >= t_off]
    out["failsafe_texts"] = [text for _, text in lowered if any(f in text.lower() for f in FAILSAFE_TEXTS)]
    out["texts_in_outage"] = [text for t, text in lowered if t <= t_on + 20 * NS_PER_S]
    t_engaged = gcs.first_text("PBVS engaged", t_off)
    out["engage_after_gnss_off_s"] = None if t_engaged is None else (t_engaged - t_off) / NS_PER_S
    out["engage_step_m"] = _max_step(gcs.samples, t_off - 3 * NS_PER_S, t_off + 15 * NS_PER_S)
    t_fix = next((t for t, fix in gcs.gps_raw if t > t_on and fix >= 3), None)
    out["gnss_fix_after_on_s"] = None if t_fix is None else (t_fix - t_on) / NS_PER_S
    out["release_after_fix_s"] = None if t_fix is None or t_released is None else (t_released - t_fix) / NS_PER_S
    # EKF2 takes GNSS back by itself (no switch on PX4): the jump is searched from GNSS's return
    # to 8 s after the daemon's release
    out["release_step_m"] = _max_step(gcs.samples, t_on, t_end)
    after = [math.hypot(n, e) for _, n, e in ekf_errors(gcs.samples, (t_released or t_end), t_end)]
    out["after_release_max_err_m"] = max(after, default=math.nan)
    out["daemon_texts"] = [t for t in gcs.texts_since(t0) if t.startswith("PBVS")]
    out["ok"] = bool(
        out["outage_samples"] >= 100
        and out["ekf_reports"] >= 50
        and out["outage_mean_err_m"] <= MEAN_ERR_MAX_M
        and out["outage_max_err_m"] <= MAX_ERR_MAX_M
        and out["abs_fraction"] >= ABS_FRACTION_MIN
        and out["mode_kept_armed"]
        and not out["failsafe_texts"]
        and out["release_after_fix_s"] is not None
        and out["release_after_fix_s"] <= RELEASE_DWELL_S + RELEASE_SLACK_S
        and out["release_step_m"] <= STEP_MAX_M
        and out["engage_step_m"] <= STEP_MAX_M
    )
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--binary", required=True, help="PX4's bin/px4 of a px4_sitl_sihlocal build")
    parser.add_argument("--mode", choices=("vision_position", "global_position_sensor"), default="vision_position")
    parser.add_argument("--outage", type=float, default=60.0, help="seconds without GNSS (default 60)")
    parser.add_argument("--settle", type=float, default=10.0, help="seconds of PBVS shadow before GNSS goes")
    parser.add_argument(
        "--duration", type=float, default=180.0, help="the sim's --duration (its report is read at its end)"
    )
    parser.add_argument("--keep", action="store_true")
    parser.add_argument("--record", action="store_true", help="the daemon's recording too (workdir/sim.rec)")
    parser.add_argument(
        "--scenario-file", help="a diagnostic variant of paper-field (same site and start): not the user's chain"
    )
    args = parser.parse_args()
    bring_up_loopback()
    workdir = Path(tempfile.mkdtemp(prefix=f"pbvs-e2e-px4-{args.mode}-"))
    result: dict = {"autopilot": "px4", "mode": args.mode, "ok": False}
    proc = start_px4(args.binary, workdir, "px4-load.log")
    try:
        result.update(asyncio.run(_load_file(args.mode)))
    except TimeoutError as exc:
        result["error"] = f"timed out waiting for {exc}"
    finally:
        stop_px4(proc)
    if "error" not in result:
        proc = start_px4(args.binary, workdir, "px4.log")  # the reboot the file asks for
        try:
            asyncio.run(_fly(args, workdir, result))
        finally:
            stop_px4(proc)
    result["params_ok"] = bool(
        "params_checked" in result
        and not result["params_missing"]
        and not result["params_differ"]
        and not result["params_type_differ"]
    )
    return report(result, workdir, args.keep)


if __name__ == "__main__":
    sys.exit(main())

"""Fly the user's whole chain against ArduCopter SITL: shipped parameters, the daemon, arm, lose GNSS, get it back.

Usage (what tests/sitl/test_sitl_end_to_end.py does), inside its own network namespace:
``unshare -rn python tools/sitl/fly_e2e.py --binary $ARDUPILOT_SITL --mode gps_input``.

1. SITL starts in a fresh directory with ``-w`` and, as defaults, ArduPilot's ``copter.parm``,
   the shipped file for the mode *whole* (``pbvs_companion/fc/params/ardupilot-<mode>.parm``)
   and the SITL-only wiring (``tools/sitl/sitl-overrides.parm``, which sets no shipped name).
   Its home is paper-field's start point on the ground, nose toward the board.
2. The daemon runs as the user runs it: ``pbvs-companion sim --scenario paper-field --realtime
   --fc-endpoint tcp:127.0.0.1:5762 --truth-from-fc`` (plus ``--fc-output-mode``, ``--duration``
   and ``--report``), from SITL's boot on.
3. A ground station on tcp:5760 waits for the EKF, switches to GUIDED, arms (the arming checks at
   their defaults: ARMING_CHECK is read back), takes off to 5 m and hovers at the start point,
   8 m from the board; a monitor on tcp:5763 (SERIAL2, the shipped file's companion port) reads
   every shipped parameter back, and records SIM_STATE (truth), GLOBAL_POSITION_INT (the EKF),
   EKF_STATUS_REPORT, HEARTBEAT and STATUSTEXT.
4. Once PBVS has a fix, GNSS is switched off in SITL (SIM_GPS1_ENABLE 0) for ``--outage`` s,
   then back on; the run ends after the daemon has handed back to GNSS.
   With ``--spoof`` GNSS stays on and is spoofed instead: SITL's own glitch offset
   (SIM_GPS1_GLTCH_X/Y, degrees of latitude/longitude added to GPS1's fix) walks away at
   ``--spoof-rate`` m/s toward ``--spoof-direction`` for ``--spoof-s`` s, then drops back to 0.

Prints one JSON line with the figures (docs/sitl.md); exit status 0 only if every target was met.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import math
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from harness import SitlStation, ekf_errors, finish_sim, fly_ardupilot, start_sim  # noqa: E402
from sitl_check import wait_until  # noqa: E402

from pbvs_companion.clock import NS_PER_S  # noqa: E402
from pbvs_companion.fc.codec import mavlink2  # noqa: E402
from pbvs_companion.fc.paramfile import shipped_param_path, shipped_params, values_equal  # noqa: E402
from pbvs_companion.reconnect import cancel_and_await  # noqa: E402

SCENARIO = "paper-field"
TAKEOFF_M = 5.0
GUIDED = 4
EKF_POS_HORIZ_ABS = 16
EKF_CONST_POS_MODE = 128
FAILSAFE_TEXTS = ("failsafe", "EKF variance", "stopped aiding", "Position estimate")
# Reported, not a failsafe: the EKF refused a fix once (e.g. after coasting through a lost lock).
GLITCH_TEXTS = ("Glitch or Compass",)
# Targets (docs/sitl.md)
MEAN_ERR_MAX_M = 1.0
MAX_ERR_MAX_M = 2.0
ABS_FRACTION_MIN = 0.95
STEP_MAX_M = 0.5
RELEASE_SLACK_S = 1.5
SPOOF_DETECT_MAX_M = 3.0  # issue 25: caught with GPS1 at most 3 m off
SPOOF_STEP_S = 0.2  # how often the glitch offset is set
BLEND_S = 8.0  # fc.output.handover.blend_s default
# fc.gnss.integrity.window_s: agreement can start only once the spoofed fixes have left the window
SPOOF_WINDOW_S = 1.0


class Station(SitlStation):
    """A plain MAVLink connection to ArduCopter SITL: a ground station (5760) or the monitor (5763)."""

    EKF_STATUS = "EKF_STATUS_REPORT"

    def __init__(self, port: int, system: int) -> None:
        super().__init__(f"tcp:127.0.0.1:{port}", system)
        self.params: dict[str, float] = {}
        self.param_log: list[tuple[int, str, float]] = []
        self.gps2_fix = 0
        self.pbvs_lock: list[tuple[int, bool]] = []  # the daemon's NAMED_VALUE_FLOAT PBVS_LOCK, forwarded

    def _truth(self, now: int, msg_type: str, msg) -> bool:
        if msg_type != "SIM_STATE":
            return False
        self.truth = (now, msg.lat_int * 1e-7, msg.lon_int * 1e-7)
        return True

    def _from_autopilot(self, heartbeat) -> bool:
        return heartbeat.get_srcComponent() == 1 and heartbeat.type == mavlink2.MAV_TYPE_QUADROTOR

    def _other(self, now: int, msg_type: str, msg) -> None:
        if msg_type == "GPS2_RAW":
            self.gps2_fix = msg.fix_type
        elif msg_type == "NAMED_VALUE_FLOAT" and msg.name == "PBVS_LOCK":
            self.pbvs_lock.append((now, msg.value > 0.5))
        elif msg_type == "PARAM_VALUE":
            self.params[msg.param_id] = msg.param_value
            self.param_log.append((now, msg.param_id, msg.param_value))

    async def open(self) -> None:
        for _ in range(100):
            try:
                await self.transport.open()
                return
            except Exception:
                await asyncio.sleep(0.2)
        raise TimeoutError(f"SITL port {self.transport.endpoint}")

    def first_lock(self) -> int | None:
        return next((t for t, lock in self.pbvs_lock if lock), None)

    def lock_fraction(self, t0: int, t1: int) -> float:
        locks = [lock for t, lock in self.pbvs_lock if t0 <= t <= t1]
        return sum(locks) / len(locks) if locks else math.nan

    def set_param(self, name: str, value: float, *, quiet: bool = False) -> None:
        if not quiet:
            print(f"{time.strftime('%H:%M:%S')} harness: {name}={value:g}", file=sys.stderr)
        self.send(mavlink2.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32))

    async def read_params(self, names: list[str]) -> dict[str, float]:
        for _ in range(3):
            for name in names:
                if name not in self.params:
                    self.send(mavlink2.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
                    await asyncio.sleep(0.02)
            await asyncio.sleep(1.0)
        return {n: self.params[n] for n in names if n in self.params}


def _home() -> tuple[float, float, float, float]:
    """SITL's --home: the scenario's start point on the ground, nose toward landmark 0 (docs/sitl.md)."""
    from pbvs_companion.model.geodesy import offset_ne_to_geodetic
    from pbvs_companion.sim.scenario import load_scenario

    scenario = load_scenario(SCENARIO)
    o, r = scenario.origin, scenario.route
    lat, lon = offset_ne_to_geodetic(o.lat_deg, o.lon_deg, r.start_north_m, r.start_east_m)
    return lat, lon, o.alt_m, math.degrees(math.atan2(-r.start_east_m, -r.start_north_m)) % 360.0


def _max_step(samples, t_switch: int | None, half_window_s: float = 3.0) -> float:
    """Largest change of the EKF's error between consecutive samples around a switch (a jump)."""
    if t_switch is None:
        return math.nan
    w = round(half_window_s * NS_PER_S)
    errs = ekf_errors(samples, t_switch - w, t_switch + w)
    return max((math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in itertools.pairwise(errs)), default=math.nan)


async def _check_params(monitor: Station, mode: str, result: dict) -> None:
    """Every shipped parameter read back: exists in this firmware, as written; and ARMING_CHECK."""
    specs = shipped_params("ardupilot", mode)
    read = await monitor.read_params([s.name for s in specs] + ["ARMING_CHECK"])
    result["params_checked"] = len(specs)
    result["params_missing"] = [s.name for s in specs if s.name not in read]
    result["params_differ"] = {
        s.name: read[s.name] for s in specs if s.name in read and not values_equal(read[s.name], s.value)
    }
    result["arming_check"] = read.get("ARMING_CHECK")


async def _arm_and_take_off(pilot: Station, result: dict, t0: int, takeoff_m: float = TAKEOFF_M) -> None:
    """GUIDED, arm on the ground (the arming checks at their defaults), take off to ``takeoff_m``."""
    await wait_until(lambda: pilot.first_text("EKF3 IMU0 is using GPS") is not None, 180, "EKF3 using GPS")
    await wait_until(lambda: pilot.first_text("PBVS: GNSS passthrough on") is not None, 60, "passthrough")
    result["passthrough_on_s"] = (pilot.first_text("PBVS: GNSS passthrough on") - t0) / NS_PER_S

    def arm() -> None:
        pilot.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        pilot.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    t_arm_try = time.monotonic_ns()
    await wait_until(lambda: pilot.armed and pilot.mode == GUIDED, 90, "armed in GUIDED", arm, every_s=3.0)
    result["armed_after_s"] = (time.monotonic_ns() - t_arm_try) / NS_PER_S
    result["prearm_texts"] = sorted({t for t in pilot.texts_since(t0) if "PreArm" in t or "Arm:" in t})
    takeoff = lambda: pilot.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, takeoff_m)  # noqa: E731
    await wait_until(lambda: pilot.relative_alt_m > takeoff_m - 0.3, 60, "take-off", takeoff, every_s=5.0)


async def _lose_gnss_and_get_it_back(args: argparse.Namespace, pilot: Station, monitor: Station) -> tuple[int, ...]:
    """Once PBVS has a fix: GNSS off for ``--outage`` s, on again, until the daemon has handed back;
    (t_off, t_on, t_released, t_end)."""
    await _pbvs_proven(args, monitor)
    t_off = time.monotonic_ns()
    monitor.set_param("SIM_GPS1_ENABLE", 0)
    await asyncio.sleep(args.outage)
    t_on = time.monotonic_ns()
    monitor.set_param("SIM_GPS1_ENABLE", 1)
    await wait_until(lambda: pilot.first_text("PBVS released", t_on) is not None, 60, "PBVS released")
    t_released = pilot.first_text("PBVS released", t_on)
    back = "GPS_PRIMARY=0" if args.mode == "gps_input" else "EKF source set 1"
    await wait_until(lambda: pilot.first_text(back, t_on) is not None, 30, "the switch back to GNSS")
    await asyncio.sleep(6.0)  # some GNSS flight after it
    return t_off, t_on, t_released, time.monotonic_ns()


async def _pbvs_proven(args: argparse.Namespace, monitor: Station) -> None:
    """Until PBVS has a fix on the FC's side and ``--settle`` s more (with ``--spoof``: the integrity
    test arms after 5 s of agreement, added up over an intermittent lock)."""
    if args.spoof:  # GPS2's fix can still be the passthrough's: the daemon's own PBVS_LOCK, held
        settle_ns = round(args.settle * NS_PER_S)

        def held() -> bool:
            now = time.monotonic_ns()
            first = monitor.first_lock()
            return first is not None and now - first >= settle_ns and monitor.lock_fraction(now - settle_ns, now) >= 0.8

        await wait_until(held, 150, f"PBVS locked {args.settle:g} s")
        return
    if args.mode == "gps_input":  # PBVS has a fix once GPS2 (its GPS_INPUT instance) has one
        await wait_until(lambda: monitor.gps2_fix >= 3, 60, "a PBVS fix on GPS2")
    else:  # nothing on the FC shows a VPE: allow the lock time seen in gps_input runs (6-10 s)
        await asyncio.sleep(15.0)
    await asyncio.sleep(args.settle)


def _set_glitch(monitor: Station, home: tuple[float, float], north_m: float, east_m: float) -> None:
    """SITL adds SIM_GPS1_GLTCH_X/Y to GPS1's latitude/longitude in degrees (libraries/SITL/SIM_GPS.cpp)."""
    from pbvs_companion.model.geodesy import offset_ne_to_geodetic

    lat, lon = offset_ne_to_geodetic(home[0], home[1], north_m, east_m)
    monitor.set_param("SIM_GPS1_GLTCH_X", lat - home[0], quiet=True)
    monitor.set_param("SIM_GPS1_GLTCH_Y", lon - home[1], quiet=True)


async def _spoof_gnss_and_stop(
    args: argparse.Namespace, pilot: Station, monitor: Station
) -> tuple[tuple[int, ...], list[tuple[int, float]]]:
    """Once PBVS is proven: GPS1's fix walked away at ``--spoof-rate`` for ``--spoof-s``, then back to
    the truth, until the daemon has handed back; (t_start, t_stop, t_released, t_end) and the
    offsets set, (t, m)."""
    await _pbvs_proven(args, monitor)
    home = _home()[:2]
    heading = math.radians(args.spoof_direction)
    offsets: list[tuple[int, float]] = []
    t_start = time.monotonic_ns()
    print(f"{time.strftime('%H:%M:%S')} harness: GPS1 glitch ramp {args.spoof_rate:g} m/s", file=sys.stderr)
    while (now := time.monotonic_ns()) - t_start < args.spoof_s * NS_PER_S:
        offset_m = args.spoof_rate * (now - t_start) / NS_PER_S
        _set_glitch(monitor, home, offset_m * math.cos(heading), offset_m * math.sin(heading))
        offsets.append((now, offset_m))
        await asyncio.sleep(SPOOF_STEP_S)
    t_stop = time.monotonic_ns()
    for _ in range(3):  # the end of the spoof must not be lost with one datagram
        _set_glitch(monitor, home, 0.0, 0.0)
        await asyncio.sleep(0.1)
    offsets.append((t_stop, 0.0))
    print(f"{time.strftime('%H:%M:%S')} harness: GPS1 glitch 0", file=sys.stderr)
    await wait_until(lambda: pilot.first_text("PBVS released", t_stop) is not None, 90, "PBVS released")
    t_released = pilot.first_text("PBVS released", t_stop)
    back = "GPS_PRIMARY=0" if args.mode == "gps_input" else "EKF source set 1"
    await wait_until(lambda: pilot.first_text(back, t_released) is not None, 30, "the switch back to GNSS")
    await asyncio.sleep(6.0)
    return (t_start, t_stop, t_released, time.monotonic_ns()), offsets


async def _fly(args: argparse.Namespace, workdir: Path) -> dict:
    result: dict = {"mode": args.mode, "spoof": args.spoof, "ok": False}
    pilot, monitor = Station(5760, 255), Station(5763, 254)
    tasks: list[asyncio.Task] = []
    sim = None
    try:
        await pilot.open()
        await monitor.open()
        tasks += [asyncio.create_task(s.heartbeats(), name=f"e2e-hb-{i}") for i, s in enumerate((pilot, monitor))]
        t0 = time.monotonic_ns()
        sim_args = ["--scenario", SCENARIO, "--realtime", "--fc-endpoint", "tcp:127.0.0.1:5762", "--truth-from-fc"]
        sim = await start_sim([*sim_args, "--fc-output-mode", args.mode], args.duration, workdir, result)
        for msg_id, hz in ((108, 20.0), (33, 20.0), (193, 5.0), (24, 5.0), (124, 5.0)):  # SIM_STATE, GPI, EKF, GPS*
            monitor.stream(msg_id, hz)
        pilot.stream(33, 5.0)
        await _check_params(monitor, args.mode, result)
        await _arm_and_take_off(pilot, result, t0)
        if args.spoof:
            times, offsets = await _spoof_gnss_and_stop(args, pilot, monitor)
            result.update(_spoof_figures(args, pilot, monitor, (t0, *times), offsets))
        else:
            times = await _lose_gnss_and_get_it_back(args, pilot, monitor)
            result.update(_figures(args, pilot, monitor, (t0, *times)))
    except TimeoutError as exc:
        result["error"] = f"timed out waiting for {exc}"
    except Exception as exc:  # report, never a bare traceback in place of the JSON line
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        result["texts"] = [t for _, t in pilot.texts][-60:]
        await cancel_and_await(tasks)
        if sim is not None:
            await finish_sim(sim, args.duration + 120, workdir, result)
        pilot.transport.close()
        monitor.transport.close()
    return result


def _figures(args, pilot: Station, monitor: Station, times: tuple[int, ...]) -> dict:
    t0, t_off, t_on, t_released, t_end = times
    out: dict = {}
    t_engaged = pilot.first_text("PBVS engaged", t_off)
    outage = ekf_errors(monitor.samples, t_off, t_on)
    radial = [math.hypot(n, e) for _, n, e in outage]
    out["outage_samples"] = len(radial)
    out["outage_mean_err_m"] = statistics.fmean(radial) if radial else math.nan
    out["outage_max_err_m"] = max(radial, default=math.nan)
    flags = [f for t, f in monitor.ekf if t_off <= t <= t_on]
    out["ekf_reports"] = len(flags)
    out["abs_fraction"] = sum(bool(f & EKF_POS_HORIZ_ABS) and not f & EKF_CONST_POS_MODE for f in flags) / max(
        1, len(flags)
    )
    modes = [(m, armed) for t, m, armed in monitor.modes if t_off <= t <= t_end]
    out["modes_seen"] = sorted({m for m, _ in modes})
    out["stayed_guided_armed"] = bool(modes) and all(m == GUIDED and armed for m, armed in modes)
    out["failsafe_texts"] = [t for t in pilot.texts_since(t_off) if any(f.lower() in t.lower() for f in FAILSAFE_TEXTS)]
    out["glitch_texts"] = [t for t in pilot.texts_since(t_off) if any(f in t for f in GLITCH_TEXTS)]
    out["engage_after_gnss_off_s"] = None if t_engaged is None else (t_engaged - t_off) / NS_PER_S
    out["engage_step_m"] = _max_step(monitor.samples, t_engaged)
    # GNSS good again: the first new 3D fix on GPS1 after SIM_GPS1_ENABLE 1
    t_fix = next((t for t, fix in monitor.gps_raw if t > t_on and fix >= 3), None)
    out["gnss_fix_after_on_s"] = None if t_fix is None else (t_fix - t_on) / NS_PER_S
    out["release_after_fix_s"] = None if t_fix is None or t_released is None else (t_released - t_fix) / NS_PER_S
    # the daemon's STATUSTEXT on the switch back (GPS_PRIMARY=0 / EKF source set 1)
    t_back = pilot.first_text("GPS_PRIMARY=0" if args.mode == "gps_input" else "EKF source set 1", t_on)
    out["switch_back_after_release_s"] = (
        None if t_back is None or t_released is None else (t_back - t_released) / NS_PER_S
    )
    out["release_step_m"] = _max_step(monitor.samples, t_back)
    after = [math.hypot(n, e) for _, n, e in ekf_errors(monitor.samples, t_back or t_end, t_end)]
    out["after_release_max_err_m"] = max(after, default=math.nan)
    out["daemon_texts"] = [t for t in pilot.texts_since(t0) if t.startswith("PBVS")]
    dwell = 5.0  # fc.gnss.release_dwell_s default
    out["ok"] = bool(
        not out_missing(out)
        and out["outage_mean_err_m"] <= MEAN_ERR_MAX_M
        and out["outage_max_err_m"] <= MAX_ERR_MAX_M
        and out["abs_fraction"] >= ABS_FRACTION_MIN
        and out["stayed_guided_armed"]
        and not out["failsafe_texts"]
        and out["release_after_fix_s"] is not None
        and out["release_after_fix_s"] <= dwell + RELEASE_SLACK_S
        and t_back is not None
        and out["release_step_m"] <= STEP_MAX_M
        and out["engage_step_m"] <= STEP_MAX_M
    )
    return out


def _spoof_figures(args, pilot: Station, monitor: Station, times: tuple[int, ...], offsets) -> dict:
    """The spoof's figures: when the integrity test fired and how far GPS1 was off then, the EKF
    against SIM_STATE while PBVS was engaged, and the release after the spoof ended."""
    t0, t_start, t_stop, t_released, t_end = times
    out: dict = {"spoof_rate_m_s": args.spoof_rate, "spoof_s": (t_stop - t_start) / NS_PER_S}
    t_engaged = pilot.first_text("PBVS engaged", t_start)
    engaged_text = next((x for t, x in pilot.texts if t == t_engaged and "PBVS engaged" in x), None)
    out["engaged_text"] = engaged_text
    out["engaged_on_integrity"] = engaged_text is not None and "GNSS off by" in engaged_text
    out["detected_after_s"] = None if t_engaged is None else (t_engaged - t_start) / NS_PER_S
    # the offset SITL had been told last when the daemon said so (5 Hz steps of 0.1 m at 0.5 m/s)
    out["offset_at_detection_m"] = (
        None if t_engaged is None else next((m for t, m in reversed(offsets) if t <= t_engaged), 0.0)
    )
    out["offset_max_m"] = max((m for _, m in offsets), default=0.0)
    out["lock_fraction_before"] = monitor.lock_fraction(t_start - round(args.settle * NS_PER_S), t_start)
    out["lock_fraction_spoof"] = monitor.lock_fraction(t_start, t_released)
    before = [math.hypot(n, e) for _, n, e in ekf_errors(monitor.samples, t_start, t_engaged or t_stop)]
    out["before_engage_max_err_m"] = max(before, default=math.nan)
    engaged = [math.hypot(n, e) for _, n, e in ekf_errors(monitor.samples, t_engaged or t_end, t_released)]
    out["engaged_samples"] = len(engaged)
    out["engaged_mean_err_m"] = statistics.fmean(engaged) if engaged else math.nan
    out["engaged_max_err_m"] = max(engaged, default=math.nan)
    # past the engage blend (blend_s 8 s, from where the EKF had been led): PBVS's own error
    t_blended = (t_engaged or t_end) + round(BLEND_S * NS_PER_S)
    blended = [math.hypot(n, e) for _, n, e in ekf_errors(monitor.samples, t_blended, t_released)]
    out["after_blend_max_err_m"] = max(blended, default=math.nan)
    flags = [f for t, f in monitor.ekf if (t_engaged or t_end) <= t <= t_released]
    out["ekf_reports"] = len(flags)
    out["abs_fraction"] = sum(bool(f & EKF_POS_HORIZ_ABS) and not f & EKF_CONST_POS_MODE for f in flags) / max(
        1, len(flags)
    )
    modes = [(m, armed) for t, m, armed in monitor.modes if t_start <= t <= t_end]
    out["stayed_guided_armed"] = bool(modes) and all(m == GUIDED and armed for m, armed in modes)
    texts = pilot.texts_since(t_start)
    out["failsafe_texts"] = [t for t in texts if any(f.lower() in t.lower() for f in FAILSAFE_TEXTS)]
    out["glitch_texts"] = [t for t in texts if any(f in t for f in GLITCH_TEXTS)]
    out["release_after_stop_s"] = (t_released - t_stop) / NS_PER_S
    t_back = pilot.first_text("GPS_PRIMARY=0" if args.mode == "gps_input" else "EKF source set 1", t_released)
    out["switch_back_after_release_s"] = None if t_back is None else (t_back - t_released) / NS_PER_S
    out["release_step_m"] = _max_step(monitor.samples, t_back)
    after = [math.hypot(n, e) for _, n, e in ekf_errors(monitor.samples, t_back or t_end, t_end)]
    out["after_release_max_err_m"] = max(after, default=math.nan)
    out["daemon_texts"] = [t for t in pilot.texts_since(t0) if t.startswith("PBVS")]
    dwell = 5.0  # fc.gnss.integrity: release after release_dwell_s of agreement
    out["ok"] = bool(
        out["engaged_on_integrity"]
        and out["offset_at_detection_m"] <= SPOOF_DETECT_MAX_M
        and out["engaged_samples"] >= 100
        and out["engaged_max_err_m"] <= MAX_ERR_MAX_M
        and out["abs_fraction"] >= ABS_FRACTION_MIN
        and out["stayed_guided_armed"]
        and not out["failsafe_texts"]
        and out["release_after_stop_s"] <= dwell + SPOOF_WINDOW_S + RELEASE_SLACK_S
        and t_back is not None
    )
    return out


def out_missing(out: dict) -> bool:
    return out["outage_samples"] < 100 or out["ekf_reports"] < 50


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--binary", required=True)
    parser.add_argument("--mode", choices=("gps_input", "vision_position"), default="gps_input")
    parser.add_argument("--outage", type=float, default=60.0, help="seconds without GNSS (default 60)")
    parser.add_argument("--settle", type=float, default=10.0, help="seconds of PBVS shadow before GNSS goes")
    parser.add_argument("--duration", type=float, default=240.0, help="the sim's --duration")
    parser.add_argument("--spoof", action="store_true", help="spoof GPS1 (SIM_GPS1_GLTCH_X/Y) instead of an outage")
    parser.add_argument("--spoof-rate", type=float, default=0.5, help="m/s the spoofed fix walks away (0.5)")
    parser.add_argument("--spoof-direction", type=float, default=45.0, help="deg from north it walks toward (45)")
    parser.add_argument("--spoof-s", type=float, default=40.0, help="seconds of the walk (40)")
    parser.add_argument("--keep", action="store_true")
    args = parser.parse_args()
    prefix = f"pbvs-e2e-{args.mode}{'-spoof' if args.spoof else ''}-"
    files = [shipped_param_path("ardupilot", args.mode)]
    return fly_ardupilot(
        args.binary, prefix, files, _home(), lambda workdir: asyncio.run(_fly(args, workdir)), args.keep
    )


if __name__ == "__main__":
    sys.exit(main())

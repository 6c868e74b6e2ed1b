"""Land ArduCopter SITL on a PBVS landmark by precision landing: the daemon's LANDING_TARGET, PLND_TYPE = 1.

Usage (what tests/sitl/test_sitl_precland.py does), inside its own network namespace:
``unshare -rn python tools/sitl/fly_precland.py --binary $ARDUPILOT_SITL``.

1. SITL starts in a fresh directory with ``-w`` and, as defaults, ArduPilot's ``copter.parm``,
   the shipped ``ardupilot-gps_input.parm`` whole, the shipped precision-landing add-on
   ``ardupilot-precland.parm`` whole, and the SITL-only wiring (``tools/sitl/sitl-overrides.parm``).
   Its home is land-on-landmark's start point on the ground, 1.5 m from the pad, nose north.
2. The daemon runs as the user runs it: ``pbvs-companion sim --scenario land-on-landmark
   --realtime --fc-endpoint tcp:127.0.0.1:5762 --truth-from-fc`` (the scenario turns
   ``[fc.landing_target]`` on): the camera renders the pad from SITL's own truth.
3. A ground station on tcp:5760 arms in GUIDED and takes off to 10 m over the start point; a
   monitor on tcp:5763 reads every shipped parameter back and records SIM_STATE (truth),
   SYS_STATUS and STATUSTEXT.
4. Once ArduPilot says ``PrecLand: Target Found`` (AC_PrecLand, its estimator initialised from a
   LANDING_TARGET) it hovers ``--hover`` s more, then LAND; the run ends when SITL disarms on
   the ground. GNSS stays on: the FC navigates as usual, the pad's place is the daemon's.

Prints one JSON line (docs/sitl.md): ``landing_error_m`` is SITL's truth at the disarm from the
pad's place, horizontally; exit status 0 only if every target was met.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fly_e2e import Station, _arm_and_take_off, _check_params  # noqa: E402
from harness import finish_sim, fly_ardupilot, start_sim  # noqa: E402
from sitl_check import wait_until  # noqa: E402

from pbvs_companion.clock import NS_PER_S  # noqa: E402
from pbvs_companion.fc.codec import mavlink2  # noqa: E402
from pbvs_companion.fc.encoders import GeoOrigin, ned_from_origin  # noqa: E402
from pbvs_companion.fc.paramfile import (  # noqa: E402
    load_param_file,
    precland_param_path,
    shipped_param_path,
    values_equal,
)
from pbvs_companion.reconnect import cancel_and_await  # noqa: E402

SCENARIO = "land-on-landmark"
HOVER_M = 10.0
LAND = 9
# Targets (docs/sitl.md; issue 26)
LANDING_ERROR_MAX_M = 0.5
VISION_POSITION = mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION  # AC_PrecLand's health in SYS_STATUS


class PrecStation(Station):
    """:class:`fly_e2e.Station`, with SYS_STATUS's precision-landing bits and the LANDING_TARGETs it sees."""

    def __init__(self, port: int, system: int) -> None:
        super().__init__(port, system)
        self.sys_status: tuple[int, int, int] | None = None  # present, enabled, healthy
        self.landing_targets = 0

    def _other(self, now: int, msg_type: str, msg) -> None:
        if msg_type == "SYS_STATUS":
            self.sys_status = (
                msg.onboard_control_sensors_present,
                msg.onboard_control_sensors_enabled,
                msg.onboard_control_sensors_health,
            )
        elif msg_type == "LANDING_TARGET":
            self.landing_targets += 1
        else:
            super()._other(now, msg_type, msg)

    def precland_healthy(self) -> bool:
        return self.sys_status is not None and all(bits & VISION_POSITION for bits in self.sys_status)


def _pad() -> tuple[float, float]:
    from pbvs_companion.sim.scenario import load_scenario

    o = load_scenario(SCENARIO).origin
    return o.lat_deg, o.lon_deg


def _home() -> tuple[float, float, float, float]:
    """SITL's --home: the scenario's start point on the ground, nose north (its fixed yaw)."""
    from pbvs_companion.model.geodesy import offset_ne_to_geodetic
    from pbvs_companion.sim.scenario import load_scenario

    scenario = load_scenario(SCENARIO)
    o, r = scenario.origin, scenario.route
    lat, lon = offset_ne_to_geodetic(o.lat_deg, o.lon_deg, r.start_north_m, r.start_east_m)
    return lat, lon, o.alt_m, r.yaw_deg % 360.0


async def _check_precland_params(monitor: PrecStation, result: dict) -> None:
    specs = load_param_file(precland_param_path())
    read = await monitor.read_params([s.name for s in specs])
    result["precland_params_missing"] = [s.name for s in specs if s.name not in read]
    result["precland_params_differ"] = {
        s.name: read[s.name] for s in specs if s.name in read and not values_equal(read[s.name], s.value)
    }


def _from_pad_m(lat: float, lon: float) -> float:
    pad = _pad()
    n, e, _ = ned_from_origin(lat, lon, 0.0, GeoOrigin(pad[0], pad[1], 0.0))
    return math.hypot(n, e)


async def _land_on_the_pad(args: argparse.Namespace, pilot: PrecStation, monitor: PrecStation, result: dict) -> None:
    t0 = time.monotonic_ns()
    await _arm_and_take_off(pilot, result, t0, HOVER_M)
    t_hover = time.monotonic_ns()
    await wait_until(lambda: pilot.first_text("PrecLand: Target Found", t0) is not None, 90, "PrecLand: Target Found")
    result["target_found_after_hover_s"] = (pilot.first_text("PrecLand: Target Found", t0) - t_hover) / NS_PER_S
    await asyncio.sleep(args.hover)
    result["precland_healthy"] = monitor.precland_healthy()
    assert monitor.truth is not None
    result["before_land_from_pad_m"] = _from_pad_m(monitor.truth[1], monitor.truth[2])
    t_land = time.monotonic_ns()
    set_land = lambda: pilot.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, LAND)  # noqa: E731
    await wait_until(lambda: pilot.mode == LAND, 10, "LAND", set_land)
    await wait_until(lambda: not pilot.armed, 120, "landed and disarmed")
    result["land_s"] = (time.monotonic_ns() - t_land) / NS_PER_S
    await asyncio.sleep(1.0)  # the last SIM_STATE on the ground
    result["landing_error_m"] = _from_pad_m(monitor.truth[1], monitor.truth[2])
    result["target_lost_texts"] = [t for t in pilot.texts_since(t_land) if "PrecLand" in t]
    result["landing_targets_seen"] = monitor.landing_targets


async def _fly(args: argparse.Namespace, workdir: Path) -> dict:
    result: dict = {"ok": False}
    pilot, monitor = PrecStation(5760, 255), PrecStation(5763, 254)
    tasks: list[asyncio.Task] = []
    sim = None
    try:
        await pilot.open()
        await monitor.open()
        tasks += [asyncio.create_task(s.heartbeats(), name=f"plnd-hb-{i}") for i, s in enumerate((pilot, monitor))]
        sim_args = ["--scenario", SCENARIO, "--realtime", "--fc-endpoint", "tcp:127.0.0.1:5762", "--truth-from-fc"]
        sim = await start_sim(sim_args, args.duration, workdir, result)
        for msg_id, hz in ((108, 20.0), (1, 2.0)):  # SIM_STATE, SYS_STATUS
            monitor.stream(msg_id, hz)
        pilot.stream(33, 5.0)
        await _check_params(monitor, "gps_input", result)
        await _check_precland_params(monitor, result)
        await _land_on_the_pad(args, pilot, monitor, result)
        result["ok"] = (
            result["precland_healthy"]
            and result["landing_error_m"] <= LANDING_ERROR_MAX_M
            and not result["precland_params_missing"]
            and not result["precland_params_differ"]
        )
    except TimeoutError as exc:
        result["error"] = f"timed out waiting for {exc}"
    except Exception as exc:  # report, never a bare traceback in place of the JSON line
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        result["texts"] = [t for _, t in pilot.texts][-40:]
        await cancel_and_await(tasks)
        if sim is not None:
            sim.terminate()  # the landing is over: the sim's report is not needed to judge it
            await finish_sim(sim, 30, workdir, result)
        pilot.transport.close()
        monitor.transport.close()
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--binary", required=True)
    parser.add_argument("--hover", type=float, default=10.0, help="seconds over the pad once the target is found")
    parser.add_argument("--duration", type=float, default=400.0, help="the sim's --duration (cut at the landing)")
    parser.add_argument("--keep", action="store_true")
    args = parser.parse_args()
    prefix = "pbvs-precland-"
    files = [shipped_param_path("ardupilot", "gps_input"), precland_param_path()]
    return fly_ardupilot(
        args.binary, prefix, files, _home(), lambda workdir: asyncio.run(_fly(args, workdir)), args.keep
    )


if __name__ == "__main__":
    sys.exit(main())

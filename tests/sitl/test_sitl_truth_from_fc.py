"""ArduCopter SITL (marker ``sitl``): ``sim --fc-endpoint tcp:127.0.0.1:5760 --truth-from-fc``.

Skipped unless ARDUPILOT_SITL names a binary (docs/sitl.md). The test runs this file as a script
inside ``unshare -rn`` (a network namespace with only ``lo``): it starts SITL with its home at
paper-field's start point (8 m south-west of the board, on the ground, nose toward it), flies it
with plain MAVLink on tcp:5762 (GUIDED, arm, take off to 5 m), then runs ``pbvs-companion sim``
against tcp:5760 with the truth taken from SITL's SIMSTATE, and prints one JSON line.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import sys
import time
from pathlib import Path

import pytest
from sitl_support import BINARY, REPO, run_in_netns, skip_without_sitl

pytestmark = pytest.mark.sitl

SCENARIO = "paper-field"
TAKEOFF_M = 5.0
SIM_DURATION_S = 25.0
MIN_FIXES = 20
# SITL-only parameters for this run (after ArduPilot's copter.parm): MAVLink 2 on tcp:5762.
OVERRIDES = "SERIAL1_PROTOCOL 2\nFS_GCS_ENABLE 0\n"


@skip_without_sitl()
def test_sim_with_truth_from_sitl_simstate_produces_sane_fixes():
    result, text, _ = run_in_netns(__file__, "--binary", BINARY, "--duration", str(SIM_DURATION_S))
    assert "error" not in result, text
    assert result["sim_returncode"] == 0, text
    report = result["report"]
    fc_truth = report["fc_truth"]
    # The truth came from SITL: SIMSTATE at about the requested 25 Hz for the whole run.
    assert fc_truth["simstate"] > 10 * SIM_DURATION_S, text
    assert fc_truth["last_sample_s"] > SIM_DURATION_S - 2.0, text
    # SITL's vehicle hovers at the start point: the truth in the report is there, 8 m from the board.
    assert 6.0 < result["truth_range_m"] < 10.0, text
    assert 3.5 < result["truth_height_m"] < 6.5, text
    # The daemon locked on and its fixes are sane against that truth (the targets are the benchmark's).
    # In real time next to SITL on a shared 2-core machine the daemon processes few of the 30 fps,
    # so the counts asked for are low: at least one fix per second of the run.
    assert report["fixes"] >= MIN_FIXES, text
    assert report["lock_fraction"] > 0.0, text
    assert report["error_radius_m"]["median"] < 1.0, text
    assert report["error_radius_m"]["max"] < 3.0, text
    assert result["ok"], text


# ---------------------------------------------------------------------------- the in-namespace driver
class _Pilot:
    """A plain MAVLink ground station on tcp:5762: GUIDED, arm, take off."""

    def __init__(self) -> None:
        from pbvs_companion.fc.codec import MavCodec
        from pbvs_companion.fc.transport import ByteTransport, parse_endpoint

        self.codec = MavCodec(255, 190)
        self.transport = ByteTransport(parse_endpoint("tcp:127.0.0.1:5762"), self._on_bytes)
        self.texts: list[str] = []
        self.armed = False
        self.relative_alt_m = math.nan
        self.ekf_flags = 0

    def _on_bytes(self, data: bytes) -> None:
        for m in self.codec.feed(data):
            t = m.get_type()
            if t == "STATUSTEXT":
                self.texts.append(m.text)
                print(f"{time.strftime('%H:%M:%S')} SITL: {m.text}", file=sys.stderr)
            elif t == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type != 6:
                self.armed = bool(m.base_mode & 128)
            elif t == "GLOBAL_POSITION_INT":
                self.relative_alt_m = m.relative_alt / 1000.0
            elif t == "EKF_STATUS_REPORT":
                self.ekf_flags = m.flags

    def send(self, msg) -> None:
        self.transport.write(self.codec.encode(msg))

    def command(self, command: int, *params: float) -> None:
        from pbvs_companion.fc.codec import mavlink2

        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(mavlink2.MAVLink_command_long_message(1, 1, command, 0, *p))

    async def heartbeats(self) -> None:
        from pbvs_companion.fc.codec import mavlink2

        while True:
            self.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # a GCS
            await asyncio.sleep(1.0)

    def saw(self, fragment: str) -> bool:
        return any(fragment in t for t in self.texts)


async def _fly_and_simulate(duration_s: float, workdir: Path) -> dict:
    from sitl_check import wait_until  # tools/sitl is on sys.path in the driver

    from pbvs_companion.fc.codec import mavlink2

    pilot = _Pilot()
    result: dict = {"ok": False}
    for _ in range(50):
        try:
            await pilot.transport.open()
            break
        except Exception:
            await asyncio.sleep(0.2)
    beat = asyncio.create_task(pilot.heartbeats(), name="sitl-pilot-heartbeat")
    try:
        t0 = time.monotonic()
        for msg_id, hz in ((33, 5.0), (193, 2.0)):  # GLOBAL_POSITION_INT, EKF_STATUS_REPORT
            pilot.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
        await wait_until(lambda: pilot.saw("EKF3 IMU0 is using GPS"), 180, "EKF3 IMU0 is using GPS")
        await wait_until(lambda: pilot.ekf_flags & 16, 60, "EKF absolute position")  # EKF_POS_HORIZ_ABS
        result["ekf_ready_s"] = time.monotonic() - t0

        def arm() -> None:
            pilot.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 4)  # custom mode 4 = GUIDED
            pilot.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)

        await wait_until(lambda: pilot.armed, 90, "armed in GUIDED", arm, every_s=3.0)
        takeoff = lambda: pilot.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M)  # noqa: E731
        await wait_until(lambda: pilot.relative_alt_m > TAKEOFF_M - 0.3, 60, "take-off", takeoff, every_s=5.0)
        await asyncio.sleep(3.0)  # settle in the hover
        result["airborne_s"] = time.monotonic() - t0

        report_path = workdir / "sim-report.json"
        cmd = [sys.executable, "-m", "pbvs_companion", "sim", "--scenario", SCENARIO, "--duration", f"{duration_s:g}"]
        cmd += ["--fc-endpoint", "tcp:127.0.0.1:5760", "--truth-from-fc", "--report", str(report_path), "--quiet"]
        sim = await asyncio.create_subprocess_exec(
            *cmd, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, cwd=REPO
        )
        out, err = await asyncio.wait_for(sim.communicate(), duration_s + 180)
        result["sim_returncode"] = sim.returncode
        result["sim_stdout"] = out.decode(errors="replace")[-2500:]
        result["sim_stderr"] = err.decode(errors="replace")[-1500:]
        if report_path.is_file():
            report = json.loads(report_path.read_text())
            result["report"] = {
                k: report.get(k)
                for k in (
                    "fixes", "lock_fraction", "frame_rate_hz", "latency_ms", "error_radius_m", "offset_north_m",
                    "offset_east_m", "predicted_sigma_m", "nees_mean", "wall_s", "fc_truth",
                )
            }  # fmt: skip
            result["truth_range_m"], result["truth_height_m"] = _truth_geometry(report_path)
        rep = result.get("report") or {}
        result["ok"] = bool(
            sim.returncode == 0
            and rep.get("fixes", 0) >= MIN_FIXES
            and (rep.get("error_radius_m") or {}).get("median", math.inf) < 1.0
        )
    except TimeoutError as exc:
        result["error"] = f"timed out waiting for {exc}"
    except Exception as exc:  # report, never a bare traceback in place of the JSON line
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        result["texts"] = pilot.texts[-25:]
        beat.cancel()
        with contextlib.suppress(BaseException):
            await beat
        pilot.transport.close()
    return result


def _truth_geometry(report_path: Path) -> tuple[float, float]:
    """Median horizontal range from the board and height above it of SITL's vehicle (the report's)."""
    fc_truth = json.loads(report_path.read_text()).get("fc_truth") or {}
    range_m, height_m = fc_truth.get("median_range_m"), fc_truth.get("median_height_m")
    return (math.nan if range_m is None else range_m), (math.nan if height_m is None else height_m)


def _driver() -> int:
    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "tools/sitl"))
    from fly_e2e import _home  # the same start point as the end-to-end flight
    from sitl_check import ardupilot_workdir, print_result, with_sitl

    parser = argparse.ArgumentParser()
    parser.add_argument("--binary", required=True)
    parser.add_argument("--duration", type=float, default=SIM_DURATION_S)
    parser.add_argument("--keep", action="store_true")
    args = parser.parse_args()
    prepared = ardupilot_workdir(args.binary, "pbvs-sitl-truth-")
    if prepared is None:
        return 2
    base, workdir = prepared
    overrides = workdir / "truth-overrides.parm"
    overrides.write_text(OVERRIDES)
    home = _home()
    # SERIAL0 without ":wait": SITL boots at once, the sim connects to 5760 once the copter hovers.
    home_text = tuple(f"{v:.7f}" for v in home)
    result = with_sitl(
        args.binary,
        workdir,
        [base, overrides],
        lambda: asyncio.run(_fly_and_simulate(args.duration, workdir)),
        home=home_text,
        extra_args=("--serial0", "tcp:0"),
    )
    result["home"] = home
    return print_result(result, workdir, args.keep)


if __name__ == "__main__":
    sys.exit(_driver())

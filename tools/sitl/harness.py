"""What fly_e2e.py (ArduCopter) and fly_e2e_px4.py (PX4) share: the ground station and the daemon's run.

:class:`SitlStation` records what both judge a flight by: the simulator's truth against the
EKF's GLOBAL_POSITION_INT, the EKF's status flags, the heartbeats' mode and arming, GPS_RAW_INT
and STATUSTEXT; a subclass names the autopilot's truth and status messages and keeps its own
parameter records. :func:`start_sim` and :func:`finish_sim` run ``pbvs-companion sim`` as the
user runs it and read its report.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from sitl_check import OVERRIDES, ardupilot_workdir, print_result, with_sitl  # noqa: E402

from pbvs_companion.fc.codec import MavCodec, mavlink2  # noqa: E402
from pbvs_companion.fc.encoders import GeoOrigin, ned_from_origin  # noqa: E402
from pbvs_companion.fc.transport import ByteTransport, parse_endpoint  # noqa: E402

# A GLOBAL_POSITION_INT is scored against a truth no older than this.
_TRUTH_MAX_AGE_NS = 100_000_000
# What the harnesses report of the daemon's own sim report.
_SIM_REPORT_KEYS = ("fixes", "lock_fraction", "frame_rate_hz", "latency_ms", "error_radius_m", "fc_truth")


class SitlStation:
    """The records, commands and streams common to a ground station on either autopilot."""

    EKF_STATUS = ""  # the message carrying the EKF's flags

    def __init__(self, endpoint: str, system: int) -> None:
        self.codec = MavCodec(system, 190)
        self.transport = ByteTransport(parse_endpoint(endpoint), self._on_bytes)
        self.texts: list[tuple[int, str]] = []
        self.truth: tuple[int, float, float] | None = None
        self.samples: list[tuple[int, float, float, float, float]] = []  # t, ekf lat/lon, truth lat/lon
        self.ekf: list[tuple[int, int]] = []
        self.modes: list[tuple[int, int, bool]] = []
        self.gps_raw: list[tuple[int, int]] = []  # t, fix type
        self.relative_alt_m = math.nan
        self.armed = False
        self.mode = -1
        self.heard = False

    def _on_bytes(self, data: bytes) -> None:
        now = time.monotonic_ns()
        for m in self.codec.feed(data):
            t = m.get_type()
            if self._truth(now, t, m):
                continue
            if t == "GLOBAL_POSITION_INT":
                self.relative_alt_m = m.relative_alt / 1000.0
                if self.truth is not None and now - self.truth[0] < _TRUTH_MAX_AGE_NS and (m.lat or m.lon):
                    self.samples.append((now, m.lat * 1e-7, m.lon * 1e-7, self.truth[1], self.truth[2]))
            elif t == self.EKF_STATUS:
                self.ekf.append((now, m.flags))
            elif t == "HEARTBEAT" and self._from_autopilot(m):
                self.heard = True
                self.armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = m.custom_mode
                self.modes.append((now, m.custom_mode, self.armed))
            elif t == "GPS_RAW_INT":
                self.gps_raw.append((now, m.fix_type))
            elif t == "STATUSTEXT":
                self.texts.append((now, m.text))
                print(f"{time.strftime('%H:%M:%S')} [{m.get_srcComponent()}] {m.text}", file=sys.stderr)
            else:
                self._other(now, t, m)

    def _truth(self, now: int, msg_type: str, msg: Any) -> bool:
        """Record the simulator's truth if ``msg`` carries it; True if it did."""
        raise NotImplementedError

    def _from_autopilot(self, heartbeat: Any) -> bool:
        """Whether a HEARTBEAT is the autopilot's own (not a GCS's or a camera's)."""
        raise NotImplementedError

    def _other(self, now: int, msg_type: str, msg: Any) -> None:
        """The autopilot-specific records (parameters, acks)."""

    def send(self, msg: Any) -> None:
        self.transport.write(self.codec.encode(msg))

    def command(self, command: int, *params: float) -> None:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(mavlink2.MAVLink_command_long_message(1, 1, command, 0, *p))

    def stream(self, msg_id: int, hz: float) -> None:
        self.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    async def heartbeats(self) -> None:
        while True:
            self.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # a GCS
            await asyncio.sleep(1.0)

    def first_text(self, fragment: str, since_ns: int = 0) -> int | None:
        return next((t for t, text in self.texts if fragment in text and t >= since_ns), None)

    def texts_since(self, since_ns: int) -> list[str]:
        return [text for t, text in self.texts if t >= since_ns]


def ekf_errors(
    samples: list[tuple[int, float, float, float, float]], t0: int, t1: int
) -> list[tuple[int, float, float]]:
    """(t, north, east) error of the EKF's position against the simulator's truth in [t0, t1]."""
    out = []
    for t, lat, lon, tlat, tlon in samples:
        if t0 <= t <= t1:
            n, e, _ = ned_from_origin(lat, lon, 0.0, GeoOrigin(tlat, tlon, 0.0))
            out.append((t, n, e))
    return out


async def start_sim(sim_args: list[str], duration_s: float, workdir: Path, result: dict) -> asyncio.subprocess.Process:
    """``pbvs-companion sim`` with ``sim_args``, its report to ``workdir/sim-report.json`` at the
    end of ``duration_s``, its output to ``workdir/sim.log``; the command goes into ``result``."""
    cmd = [sys.executable, "-m", "pbvs_companion", "sim", *sim_args]
    cmd += ["--duration", f"{duration_s:g}", "--report", str(workdir / "sim-report.json"), "--quiet"]
    result["command"] = " ".join(cmd[2:])
    with (workdir / "sim.log").open("w") as sim_log:
        return await asyncio.create_subprocess_exec(*cmd, stdout=sim_log, stderr=sim_log, cwd=REPO)


async def finish_sim(sim: asyncio.subprocess.Process, timeout_s: float, workdir: Path, result: dict) -> None:
    """Wait for the sim to write its report (killed after ``timeout_s``); its figures into ``result``."""
    with contextlib.suppress(Exception):
        await asyncio.wait_for(sim.wait(), timeout_s)
    if sim.returncode is None:
        sim.kill()
    result["sim_returncode"] = sim.returncode
    report_path = workdir / "sim-report.json"
    if report_path.is_file():
        rep = json.loads(report_path.read_text())
        result["sim_report"] = {k: rep.get(k) for k in _SIM_REPORT_KEYS}


def report(result: dict, workdir: Path, keep: bool) -> int:
    """Print the run's JSON line; ``ok`` only with the parameters as shipped and no error. The
    working directory is removed after a good run unless ``keep``. The exit status."""
    result["ok"] = bool(result.get("ok") and result["params_ok"] and "error" not in result)
    return print_result(result, workdir, keep)


def fly_ardupilot(binary: str, prefix: str, param_files: list[Path], home: tuple, drive, keep: bool) -> int:
    """One ArduCopter SITL flight: copter.parm, ``param_files`` (the shipped ones) and the test
    overrides, SITL at ``home`` (lat, lon, alt, yaw) with serial0 on TCP, ``drive(workdir)``'s
    result dict judged and printed by :func:`report`. The exit status (2: no copter.parm)."""
    prepared = ardupilot_workdir(binary, prefix)
    if prepared is None:
        return 2
    base, workdir = prepared
    result = with_sitl(
        binary,
        workdir,
        [base, *param_files, OVERRIDES],
        lambda: drive(workdir),
        home=tuple(f"{v:.7f}" for v in home),
        extra_args=("--serial0", "tcp:0"),
    )
    result["params_ok"] = not result.get("params_missing") and not result.get("params_differ")
    return report(result, workdir, keep)

"""Shared pieces of the fault tests: a short, cheap scenario and a watcher on the virtual clock."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import subprocess
import sys
import textwrap
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pbvs_companion import clock
from pbvs_companion.daemon.recorder import read_records
from pbvs_companion.fc.gpstime import GPS_EPOCH_UNIX_S, GPS_LEAP_SECONDS, WEEK_MS
from pbvs_companion.model.geodesy import local_ne_m
from pbvs_companion.sim.runner import SimOptions, SimResult, run_simulation
from pbvs_companion.sim.scenario import Scenario, load_scenario, parse_scenario

NS = 1_000_000_000
# What a fix-3 GPS_INPUT may lag its fix by, beyond max_fix_age_ms: loopback UDP on the virtual
# clock arrives within the same loop pass; this covers a loaded machine's scheduling.
TRANSPORT_SLACK_NS = 50_000_000


def fast_scenario(
    world_s: float = 60.0, *, seed: int = 3, gnss_bad_from_s: float | None = None, jitter: bool = True
) -> Scenario:
    """gnss-dropout (1 m ArUco, hover 10 m away) at 640x360, 15 fps, no blur: cheap to render.

    ``world_s`` is the scenario's duration: the world (vehicle truth, noise) is defined that long
    and a fault script must end inside it: past ``duration_s`` + 2 s the vehicle only hovers at its
    last pose, which is not the scenario any more. A hook that runs the whole fault script returns
    True and the run ends with the script (see :func:`script_in_world`).
    """
    data = load_scenario("gnss-dropout").model_dump()
    data["duration_s"] = world_s
    data["seed"] = seed
    data["camera"].update(width_px=640, height_px=360, frame_rate_hz=15.0, motion_blur=False)
    good = {"start_s": 0.0, "fix_type": 3, "hdop": 0.8, "h_acc_m": 1.0, "satellites": 14}
    profile = [good]
    if gnss_bad_from_s is not None:
        profile.append({"start_s": gnss_bad_from_s, "fix_type": 3, "hdop": 15.0, "h_acc_m": 12.0, "satellites": 5})
    data["gnss"]["profile"] = profile
    if not jitter:
        data["gimbal"].update(jitter_yaw_rms_deg=0.0, jitter_pitch_rms_deg=0.0, jitter_roll_rms_deg=0.0)
    return parse_scenario(data)


@dataclass(slots=True)
class Sample:
    t_s: float
    status: dict[str, Any]
    status_file: dict[str, Any]


@dataclass(slots=True)
class Watcher:
    """Polls ``daemon.status()`` and the status file every ``period_s`` of simulated time."""

    daemon: Any
    t0_ns: int
    status_path: Path
    period_s: float = 0.05
    samples: list[Sample] = field(default_factory=list)
    _task: asyncio.Task[None] | None = None

    def now_s(self) -> float:
        return (clock.monotonic_ns() - self.t0_ns) / NS

    def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name="fault-watcher")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    async def _run(self) -> None:
        while True:
            try:
                on_disk = json.loads(self.status_path.read_text(encoding="utf-8"))
            except (FileNotFoundError, json.JSONDecodeError):
                on_disk = {}
            self.samples.append(Sample(self.now_s(), self.daemon.status(), on_disk))
            await asyncio.sleep(self.period_s)

    async def sleep_until(self, t_s: float) -> None:
        await asyncio.sleep(max(0.0, t_s - self.now_s()))

    async def wait_for_tracking(self, fixes: int = 10, timeout_s: float = 15.0) -> None:
        """Until the daemon has made ``fixes`` fixes (acquisition time varies with the machine's load)."""
        deadline = self.now_s() + timeout_s
        while self.daemon.counters.fixes < fixes and self.now_s() < deadline:  # noqa: ASYNC110
            await asyncio.sleep(0.1)

    def first(self, after_s: float, predicate: Any) -> Sample | None:
        return next((s for s in self.samples if s.t_s >= after_s and predicate(s)), None)


@dataclass(slots=True)
class FaultRun:
    """What a fault script acts on: the simulator's daemon and peers, and the watcher on them."""

    daemon: Any
    emulator: Any
    peer: Any
    camera: Any
    world: Any
    t0_ns: int
    w: Watcher


def run_fault_script(
    tmp_path: Path,
    script: Callable[[FaultRun], Awaitable[None]],
    scenario: Scenario,
    record: Path | None = None,
    hooks: dict[str, Callable[..., Any]] | None = None,
) -> tuple[SimResult, Watcher]:
    """Fly ``scenario`` and run ``script`` once the simulator has started, a :class:`Watcher`
    polling the status meanwhile; the run ends with the script, which must end inside the world.
    ``hooks``: the simulator's other hooks (``endpoints``)."""
    runs: list[FaultRun] = []

    async def started(*, daemon, emulator, peer, camera, t0_ns, world):
        w = Watcher(daemon, t0_ns, tmp_path / "status.json")
        runs.append(FaultRun(daemon, emulator, peer, camera, world, t0_ns, w))
        w.start()
        try:
            await script(runs[0])
        finally:
            await w.stop()
        return True  # the run ends with the script

    options = SimOptions(
        scenario=scenario, work_dir=tmp_path, record=record, hooks={**(hooks or {}), "started": started}
    )
    result = run_simulation(options)
    w = runs[0].w
    assert script_in_world(w, scenario)
    return result, w


def script_in_world(watcher: Watcher, scenario: Scenario) -> bool:
    """Whether the fault script ended while the simulated world was still defined."""
    return bool(watcher.samples) and watcher.samples[-1].t_s < scenario.duration_s


def recorded(path: Path, kind: str) -> list[dict[str, Any]]:
    return [r for r in read_records(path) if r["kind"] == kind]


def fix_times_ns(record: Path) -> list[int]:
    return sorted(r["t_ns"] for r in recorded(record, "Fix"))


def unbacked_gps_inputs(peer: Any, fix_times: list[int], max_fix_age_ms: float) -> list[Any]:
    """GPS_INPUTs with fix_type >= 3 that no fix younger than max_fix_age_ms (+ slack) backs."""
    import bisect

    bad = []
    for rec in peer.messages("GPS_INPUT"):
        if rec.msg.fix_type < 3:
            continue
        i = bisect.bisect_right(fix_times, rec.t_ns)
        newest = fix_times[i - 1] if i else None
        if newest is None or rec.t_ns - newest > max_fix_age_ms * 1e6 + TRANSPORT_SLACK_NS:
            bad.append(rec)
    return bad


def gps_input_errors_m(
    peer: Any, world: Any, t0_ns: int, wall_minus_monotonic_ns: int | None = None
) -> list[tuple[float, float, float]]:
    """(t_s, horizontal distance from the truth, claimed horiz_accuracy) of each fix-3 GPS_INPUT.

    Each is scored against the truth at the instant it is valid for (its GPS week and ms, mapped
    back through ``wall_minus_monotonic_ns``, the process clock's UTC offset), not at its arrival:
    a fix the host delivers late is not a wrong fix. Without the offset, or for a GPS_INPUT without
    GPS time, at its arrival.
    """
    origin = world.origin
    out = []
    for rec in peer.messages("GPS_INPUT"):
        if rec.msg.fix_type < 3:
            continue
        t_ns = rec.t_ns
        if wall_minus_monotonic_ns is not None and rec.msg.time_week > 0:
            gps_ms = rec.msg.time_week * WEEK_MS + rec.msg.time_week_ms
            unix_ms = gps_ms + (GPS_EPOCH_UNIX_S - GPS_LEAP_SECONDS) * 1000
            t_ns = unix_ms * 1_000_000 - wall_minus_monotonic_ns
            # A wrong mapping would score every fix at the wrong truth: it must lie just before arrival.
            assert rec.t_ns - 2 * NS < t_ns <= rec.t_ns + 2_000_000, (t_ns - rec.t_ns) / NS
        t_s = (t_ns - t0_ns) / NS
        truth = world.vehicle.state(t_s, geodetic=False).position_ned_m
        n, e = local_ne_m(origin.lat_deg, origin.lon_deg, rec.msg.lat * 1e-7, rec.msg.lon * 1e-7)
        out.append((t_s, math.hypot(n - truth[0], e - truth[1]), float(rec.msg.horiz_accuracy)))
    return out


def daemon_alive(daemon: Any) -> list[str]:
    """Names of the daemon's and its links' tasks that are no longer running (should be none)."""
    tasks = dict(daemon._tasks)
    tasks["gimbal-link"] = daemon.gimbal._task
    for task in daemon.fc._tasks:
        tasks[task.get_name()] = task
    return [name for name, task in tasks.items() if task is None or task.done()]


def spawn_cli(*args: str) -> subprocess.Popen[str]:
    """``pbvs-companion ARGS`` as a user starts it, its output piped."""
    return subprocess.Popen(
        [sys.executable, "-m", "pbvs_companion", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def stop_process(proc: subprocess.Popen[str]) -> None:
    """Terminate ``proc`` if it still runs; kill it after 5 s."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


# Landmark 0 of the fault scenarios' site, as a config file surveys it.
_CONFIG_HEAD = """version = 1
[[site.landmarks]]
marker_id = 0
lat_deg = 26.054807
lon_deg = 119.198058
alt_m = 10.0
"""


def write_config(path: Path, sections: str) -> Path:
    """A config file at ``path``: landmark 0 of the fault scenarios' site, then ``sections``
    (dedented; its first lines may go on with the landmark's own keys)."""
    path.write_text(_CONFIG_HEAD + textwrap.dedent(sections).lstrip("\n"), encoding="utf-8")
    return path

"""Soak benchmark: paper-field-like flights on the virtual clock; RSS, tasks, queues, errors.

    python tools/soak.py --minutes 30            # 640x360 at 15 fps, no blur, the board 3x larger
    python tools/soak.py --minutes 5 --full-size # paper-field's 1920x1080 at 30 fps with blur

Not in CI (tests/integration/faults/test_faults_soak.py runs a 2-minute version). One daemon flies
paper-field's route (hover, P1, P2, back) over and over, its GNSS degrading and recovering on
paper-field's 90 s cycle (so PBVS engages and releases every cycle), for the whole simulated
duration, as fast as the machine renders and processes the frames (rendered in the simulator's
render process, ahead of their arrival, so its memory is not in the daemon's RSS). Prints the RSS after warm-up and at the end and their difference
(target <= 5 MB), the task count, the queue depths, the position error vs truth (median, p99,
max), its integrity (mean NEES, estimates outside their own 99.9 % ellipse), the tracking gaps
over 2 s and the daemon's error counters, with the machine. The landmark is scaled with the
camera's width, so that it covers as many pixels as paper-field's board does at 1920 px.

The harness's own records are drained at every sample (the collected estimates are reduced to
their error and dropped, the test peer's received-message log is cleared, the camera's truth
log emptied) so that the RSS measures the daemon; what the simulator keeps that a hook cannot
reach (its 5 Hz GNSS log) is estimated and reported beside it.
"""

from __future__ import annotations

import argparse
import array
import asyncio
import bisect
import json
import math
import os
import platform
import sys
import time
from typing import Any

import numpy as np

from pbvs_companion import clock
from pbvs_companion.clock import NS_PER_S
from pbvs_companion.model.geodesy import local_ne_m
from pbvs_companion.sim.runner import SimOptions, run_simulation
from pbvs_companion.sim.scenario import Scenario, load_scenario, parse_scenario
from pbvs_companion.sim.vehicle import plan_route

_NEES_99_9 = 13.8155  # chi-square, 2 degrees of freedom, 99.9 %
GNSS_CYCLE_S = 90.0  # paper-field: good, degraded from 20 s, good again from 80 s
# Bytes per entry of the runner's GNSS log, a list of (t_s, north_m, east_m) tuples.
_GNSS_LOG_ENTRY_BYTES = sys.getsizeof((0.0, 0.0, 0.0)) + 3 * sys.getsizeof(0.0) + 8


def rss_mb() -> float:
    with open("/proc/self/statm", encoding="ascii") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as handle:
            model = next((line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")), model)
    except OSError:
        pass
    return (
        f"{os.cpu_count()} cores, {model}, Python {platform.python_version()}, {platform.system()} {platform.release()}"
    )


def soak_scenario(
    duration_s: float,
    *,
    width_px: int = 640,
    height_px: int = 360,
    frame_rate_hz: float = 15.0,
    motion_blur: bool = False,
    truth_rate_hz: float = 100.0,
) -> Scenario:
    """paper-field with its waypoints flown in a loop and its GNSS cycle repeated for ``duration_s``.

    The truth grid is 100 Hz (not 500): 30 minutes at 500 Hz would be a 110 MB array for a
    route smoothed over 0.4 s and a body shake below 2 Hz.
    """
    data = load_scenario("paper-field").model_dump()
    data["name"] = "soak"
    data["duration_s"] = duration_s
    data["truth_rate_hz"] = truth_rate_hz
    # (the intrinsics follow from the size and the field of view)
    # A board as many pixels wide as paper-field's at 1920 px: at 640 px its 0.1 m squares are 5 px
    # at the far waypoints and tracking, not the daemon, would be what the soak measured.
    scale = float(data["camera"]["width_px"]) / width_px
    data["camera"].update(width_px=width_px, height_px=height_px, frame_rate_hz=frame_rate_hz, motion_blur=motion_blur)
    for landmark in data["site"]["landmarks"]:
        landmark["square_m"] *= scale
        landmark["aruco_side_m"] *= scale
    cycle = [dict(wp) for wp in data["route"]["waypoints"]]
    cycle[-1]["hover_s"] = max(cycle[-1]["hover_s"], 10.0)  # hover at the start point too
    waypoints = list(cycle)
    probe = dict(data)
    # Append cycles until the route outlasts the run (its last leg then holds for the margin).
    while True:
        probe["route"] = {**data["route"], "waypoints": waypoints}
        legs = plan_route(parse_scenario(probe).route)
        if legs[-1].t0_s >= duration_s + 5.0:
            break
        waypoints = waypoints + [dict(wp) for wp in cycle]
    data["route"]["waypoints"] = waypoints
    profile = data["gnss"]["profile"]
    data["gnss"]["profile"] = [
        {**point, "start_s": point["start_s"] + k * GNSS_CYCLE_S}
        for k in range(math.ceil(duration_s / GNSS_CYCLE_S) + 1)
        for point in profile
    ]
    return parse_scenario(data)


def _stats(values: array.array) -> dict[str, float | None]:
    if not values:
        return {"n": 0, "median": None, "p99": None, "max": None}
    a = np.frombuffer(values, dtype=np.float64)
    return {
        "n": int(a.size),
        "median": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


class _Soak:
    """What the soak gathers while the daemon flies: the samples, each estimate's error, the
    output latencies, the tracking gaps and the counts; the harness's own logs are drained here."""

    def __init__(self, sample_s: float, progress: bool) -> None:
        self.sample_s = sample_s
        self.progress = progress
        self.samples: list[dict[str, Any]] = []
        self.err_m = array.array("d")  # horizontal error of each healthy estimate vs truth
        self.err_engaged_m = array.array("d")
        self.latency_ms = array.array("d")  # estimate to FC output
        self.fix_gaps_s = array.array("d")  # the intervals over 2 s between consecutive fixes
        self.counts = {
            "gps_input_fix3": 0,
            "estimates": 0,
            "estimates_unhealthy": 0,
            "fixes": 0,
            "detections": 0,
            "nees_sum": 0.0,
            "outside_99_9": 0,
        }
        self.wall0 = time.monotonic()
        self._last_fix_ns: int | None = None
        self._seen_change_ns = 0
        self._sampler: asyncio.Task[None] | None = None  # kept referenced for the run's length

    async def started(self, *, daemon, emulator, peer, camera, t0_ns, world) -> None:
        """The simulator's ``started`` hook: sample the daemon every ``sample_s`` from now on."""
        del emulator
        self._seen_change_ns = t0_ns
        self._sampler = asyncio.create_task(self._sample_loop(daemon, peer, camera, t0_ns, world), name="soak-sampler")

    def _drain_estimates(self, collector, world) -> None:
        origin = world.origin
        changes = collector.engaged  # (t_s, engaged) of each transition: a few per GNSS cycle
        change_t_s = [c[0] for c in changes]
        for t_s, est in collector.estimates:
            self.counts["estimates"] += 1
            if not est.healthy:
                self.counts["estimates_unhealthy"] += 1
                continue
            truth = world.vehicle.state(t_s, geodetic=False).position_ned_m
            n, e = local_ne_m(origin.lat_deg, origin.lon_deg, est.lat_deg, est.lon_deg)
            err = math.hypot(n - truth[0], e - truth[1])
            self.err_m.append(err)
            d = np.array([n - truth[0], e - truth[1]])
            cov = np.array(est.cov_ne_m2, dtype=float).reshape(2, 2)
            nees = float(d @ np.linalg.solve(cov, d))
            self.counts["nees_sum"] += nees
            if nees > _NEES_99_9:
                self.counts["outside_99_9"] += 1
            i = bisect.bisect_right(change_t_s, t_s)
            if i and changes[i - 1][1]:
                self.err_engaged_m.append(err)

    def _drain(self, collector, peer, camera, world) -> None:
        """Reduce what the collector, the camera and the test peer gathered, and empty them."""
        self._drain_estimates(collector, world)
        self.latency_ms.extend(collector.latencies_ms)
        self.counts["fixes"] += len(collector.fixes)
        for fix, _outcome in collector.fixes:
            if self._last_fix_ns is not None and fix.t_ns - self._last_fix_ns > 2 * NS_PER_S:
                self.fix_gaps_s.append((fix.t_ns - self._last_fix_ns) / NS_PER_S)
            self._last_fix_ns = fix.t_ns
        self.counts["detections"] += len(collector.detections)
        for lst in (collector.estimates, collector.latencies_ms, collector.fixes, collector.detections):
            lst.clear()
        collector.frames_detected.clear()
        camera.truth_log.clear()
        self.counts["gps_input_fix3"] += sum(
            1 for r in peer.received if r.msg.get_type() == "GPS_INPUT" and r.msg.fix_type >= 3
        )
        peer.received.clear()
        peer.gps_raw_sent.clear()

    def _new_mode_changes(self, daemon, t0_ns: int) -> list[tuple[float, str]]:
        """The servo's mode changes since the last sample (its deque keeps the newest 256)."""
        fresh = [c for c in daemon.modes.changes if c.t_ns > self._seen_change_ns]
        if fresh:
            self._seen_change_ns = fresh[-1].t_ns
        return [(round((c.t_ns - t0_ns) / NS_PER_S, 2), c.new.name) for c in fresh]

    def _sample(self, daemon, camera, t0_ns: int, recent: array.array) -> dict[str, Any]:
        status = daemon.status()
        gimbal = daemon.gimbal.health()
        return {
            "t_s": (clock.monotonic_ns() - t0_ns) / NS_PER_S,
            "wall_s": time.monotonic() - self.wall0,
            "rss_mb": rss_mb(),
            "tasks": len(asyncio.all_tasks()),
            "daemon_tasks_dead": [n for n, t in daemon._tasks.items() if t.done()],
            "frame_queue": len(camera._queue) if camera._queue is not None else 0,
            "camera_deliveries": len(camera._deliveries),
            "gimbal_queue": len(daemon.gimbal._queue),
            "gimbal_queue_dropped": gimbal.queue_dropped,
            "joint_history": len(daemon._joints),
            "fc_pending": len(daemon.fc.retries),
            "loop_scheduled": len(getattr(asyncio.get_running_loop(), "_scheduled", ())),
            "engaged": daemon.fc.engaged,
            "fixes": daemon.counters.fixes,
            "state": status["state"],
            "mode_changes": self._new_mode_changes(daemon, t0_ns),
            # the healthy estimates since the last sample vs truth
            "error_median_m": float(np.median(recent)) if recent else None,
            "error_max_m": max(recent) if recent else None,
            "errors": status["errors"],
        }

    async def _sample_loop(self, daemon, peer, camera, t0_ns: int, world) -> None:
        collector = daemon._observers[0]  # the simulator's report collector
        while True:
            n_before = len(self.err_m)
            self._drain(collector, peer, camera, world)
            s = self._sample(daemon, camera, t0_ns, self.err_m[n_before:])
            self.samples.append(s)
            if self.progress:
                print(
                    f"t={s['t_s']:7.1f} s wall={s['wall_s']:7.1f} s rss={s['rss_mb']:7.2f} MB tasks={s['tasks']} "
                    f"fixes={s['fixes']} engaged={s['engaged']} err_max={s['error_max_m']}",
                    file=sys.stderr,
                    flush=True,
                )
            await asyncio.sleep(self.sample_s)


def soak(
    duration_s: float,
    *,
    warmup_s: float = 60.0,
    sample_s: float = 10.0,
    scenario: Scenario | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Run ``duration_s`` simulated seconds; return the samples and a summary."""
    scenario = scenario if scenario is not None else soak_scenario(duration_s)
    run = _Soak(sample_s, progress)
    result = run_simulation(SimOptions(scenario=scenario, hooks={"started": run.started}))
    wall_s = time.monotonic() - run.wall0
    summary = {
        "simulated_s": duration_s,
        "wall_s": round(wall_s, 1),
        "speed_x_realtime": round(duration_s / wall_s, 2) if wall_s > 0 else None,
        "machine": machine(),
        "camera": f"{scenario.camera.width_px}x{scenario.camera.height_px} at {scenario.camera.frame_rate_hz:g} fps, "
        f"blur {'on' if scenario.camera.motion_blur else 'off'}",
        **_resources(run.samples, warmup_s, scenario.gnss.rate_hz),
        "errors": result.status.get("errors", run.samples[-1]["errors"]),
        "counters": result.status.get("counters"),
        "engage_transitions": len(result.trace.engaged_t_s) - 1,
        **_accuracy(run),
    }
    return {"summary": summary, "samples": run.samples}


def _resources(samples: list[dict[str, Any]], warmup_s: float, gnss_rate_hz: float) -> dict[str, Any]:
    """RSS, tasks and queue depths after the warm-up."""
    after = [s for s in samples if s["t_s"] >= warmup_s] or samples
    first, last = after[0], after[-1]
    t = np.array([s["t_s"] for s in after])
    rss = np.array([s["rss_mb"] for s in after])
    slope = float(np.polyfit(t, rss, 1)[0]) * 3600.0 if len(after) >= 3 else None
    gnss_entries = round((last["t_s"] - first["t_s"]) * gnss_rate_hz)

    def span(key: str) -> list[int]:
        return [min(s[key] for s in after), max(s[key] for s in after)]

    return {
        "warmup_s": warmup_s,
        "rss_after_warmup_mb": round(first["rss_mb"], 2),
        "rss_end_mb": round(last["rss_mb"], 2),
        "rss_max_mb": round(float(rss.max()), 2),
        "rss_growth_after_warmup_mb": round(last["rss_mb"] - first["rss_mb"], 2),
        "rss_slope_mb_per_h": None if slope is None else round(slope, 2),
        "harness_gnss_log_growth_mb_est": round(gnss_entries * _GNSS_LOG_ENTRY_BYTES / 1e6, 2),
        "tasks_min_max": span("tasks"),
        "frame_queue_min_max": span("frame_queue"),
        "camera_deliveries_min_max": span("camera_deliveries"),
        "gimbal_queue_min_max": span("gimbal_queue"),
        "gimbal_queue_dropped": last["gimbal_queue_dropped"],
        "joint_history_min_max": span("joint_history"),
        "fc_pending_min_max": span("fc_pending"),
        "loop_scheduled_min_max": span("loop_scheduled"),
        "dead_tasks": sorted({n for s in samples for n in s["daemon_tasks_dead"]}),
    }


def _accuracy(run: _Soak) -> dict[str, Any]:
    """The estimates' error vs truth, their integrity, the output latency and the tracking gaps."""
    counts, err_m = run.counts, run.err_m
    return {
        "fixes": counts["fixes"],
        "estimates": counts["estimates"],
        "estimates_unhealthy": counts["estimates_unhealthy"],
        "gps_input_fix3_at_fc": counts["gps_input_fix3"],
        "error_m": _stats(err_m),
        "error_engaged_m": _stats(run.err_engaged_m),
        # Integrity: a healthy estimate whose error is outside its own 99.9 % ellipse is a wrong
        # position the FC would have believed (expected: 0.1 % of them; mean NEES 2 if honest).
        "nees_mean": round(counts["nees_sum"] / len(err_m), 2) if err_m else None,
        "outside_99_9_percent_ellipse": counts["outside_99_9"],
        "outside_99_9_fraction": round(counts["outside_99_9"] / len(err_m), 5) if err_m else None,
        "output_latency_ms": _stats(run.latency_ms),
        # Tracking lost for more than 2 s: how often and how long (a fix is one tracked frame).
        "fix_gaps_over_2s": {
            "count": len(run.fix_gaps_s),
            "total_s": round(sum(run.fix_gaps_s), 1),
            **_stats(run.fix_gaps_s),
        },
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="simulated minutes (default 30)")
    parser.add_argument("--warmup-s", type=float, default=60.0, help="simulated seconds before the RSS baseline")
    parser.add_argument("--sample-s", type=float, default=10.0, help="simulated seconds between samples")
    parser.add_argument("--full-size", action="store_true", help="1920x1080 at 30 fps with blur, as paper-field")
    parser.add_argument("--samples", type=argparse.FileType("w"), help="write every sample as JSON here")
    parser.add_argument("--progress", action="store_true", help="print each sample to stderr")
    args = parser.parse_args(argv)
    duration_s = args.minutes * 60.0
    if duration_s <= args.warmup_s:
        parser.error("--minutes must be longer than the warm-up")
    if args.full_size:
        scenario = soak_scenario(duration_s, width_px=1920, height_px=1080, frame_rate_hz=30.0, motion_blur=True)
    else:
        scenario = soak_scenario(duration_s)
    out = soak(duration_s, warmup_s=args.warmup_s, sample_s=args.sample_s, scenario=scenario, progress=args.progress)
    print(json.dumps(out["summary"], indent=2))
    if args.samples is not None:
        json.dump(out["samples"], args.samples)
    return 0


if __name__ == "__main__":
    sys.exit(main())

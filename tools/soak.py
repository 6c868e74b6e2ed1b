"""Soak benchmark: paper-field-like flights on the virtual clock; RSS, tasks, queues, errors.

    python tools/soak.py --minutes 30

Not in CI (tests/integration/faults/test_faults_soak.py runs a short version). Prints the RSS
growth after warm-up (target <= 5 MB), the task count, queue depths and the error counters.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from typing import Any

from pbvs_companion import clock
from pbvs_companion.sim.runner import SimOptions, run_simulation
from pbvs_companion.sim.scenario import load_scenario, parse_scenario

_NS = 1_000_000_000


def rss_mb() -> float:
    with open("/proc/self/statm", encoding="ascii") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def soak(duration_s: float, *, warmup_s: float = 20.0, sample_s: float = 5.0, small: bool = True) -> dict[str, Any]:
    """Run ``duration_s`` simulated seconds of paper-field; return the samples and a summary."""
    data = load_scenario("paper-field").model_dump()
    data["duration_s"] = duration_s
    if small:
        data["camera"].update(width_px=640, height_px=360, frame_rate_hz=15.0, motion_blur=False)
    scenario = parse_scenario(data)
    samples: list[dict[str, Any]] = []

    async def started(*, daemon, emulator, peer, camera, t0_ns, world):
        del emulator, peer, world

        async def sampler() -> None:
            while True:
                status = daemon.status()
                samples.append(
                    {
                        "t_s": (clock.monotonic_ns() - t0_ns) / _NS,
                        "rss_mb": rss_mb(),
                        "tasks": len(asyncio.all_tasks()),
                        "daemon_tasks_dead": [n for n, t in daemon._tasks.items() if t.done()],
                        "frame_queue": len(camera._queue) if camera._queue is not None else 0,
                        "camera_deliveries": len(camera._deliveries),
                        "gimbal_queue": len(daemon.gimbal._queue),
                        "errors": status["errors"],
                    }
                )
                await asyncio.sleep(sample_s)

        task = asyncio.create_task(sampler(), name="soak-sampler")
        daemon._soak_sampler = task  # kept referenced for the run's length

    wall0 = time.monotonic()
    result = run_simulation(SimOptions(scenario=scenario, hooks={"started": started}))
    after = [s for s in samples if s["t_s"] >= warmup_s] or samples
    summary = {
        "simulated_s": duration_s,
        "wall_s": time.monotonic() - wall0,
        "machine": f"{os.cpu_count()} cores",
        "rss_growth_after_warmup_mb": after[-1]["rss_mb"] - after[0]["rss_mb"] if after else None,
        "tasks_min_max": (min(s["tasks"] for s in after), max(s["tasks"] for s in after)) if after else None,
        "max_frame_queue": max(s["frame_queue"] for s in after) if after else None,
        "max_gimbal_queue": max(s["gimbal_queue"] for s in after) if after else None,
        "dead_tasks": sorted({n for s in samples for n in s["daemon_tasks_dead"]}),
        "errors": result.status["errors"],
        "fixes": result.report["fixes"],
    }
    return {"summary": summary, "samples": samples}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--full-size", action="store_true", help="render 1920x1080 as in paper-field")
    args = parser.parse_args(argv)
    out = soak(args.minutes * 60.0, small=not args.full_size)
    print(json.dumps(out["summary"], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

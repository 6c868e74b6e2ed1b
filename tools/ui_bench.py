#!/usr/bin/env python3
"""The operator's side measured (docs/operator.md, "Measured"):

    .venv/bin/python tools/ui_bench.py [--seconds 15] [--browsers 3] [--screenshot FILE.png]

1. MAVLink: the operator's command from a "GCS" (system 255) through the autopilot test peer on
   loopback, 60 times: the time from the peer's send to the COMMAND_ACK's arrival.
2. The page, while ``sim`` flies the real daemon in real time: headless chromium (Debian's, via
   Selenium) loads it; the time from navigation to the first live state, the state's lag behind
   the daemon (same machine, same wall clock), the daemon process's CPU with no page and with one
   page watching, and the longest gap between two IMU samples the daemon handled, without pages
   and with ``--browsers`` pages watching.
Prints one JSON object. Figures from this shared 2-core VM: quote `uptime` with them.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "integration" / "ui"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float("nan")


async def mavlink_acks(count: int) -> dict:
    from pbvs_companion.config.fc import FcConfig
    from pbvs_companion.fc import FcLink, LinkState
    from pbvs_companion.fc.codec import MavCodec, mavlink2
    from pbvs_companion.fc.commands import COMMAND_ID, Action, OperatorCommands
    from pbvs_companion.sim.fc_peer import AutopilotPeer

    acked = asyncio.Event()
    peer = AutopilotPeer(
        "udp:127.0.0.1:0", "ardupilot", on_message=lambda rec: rec.type == "COMMAND_ACK" and acked.set()
    )
    await peer.start()
    link = FcLink(FcConfig.model_validate({"endpoint": f"udpout:127.0.0.1:{peer.port}"}))
    commands = OperatorCommands(link, (255,))
    link.command_handler = commands.on_command
    gcs = MavCodec(255, 190)
    latencies_ms = []
    try:
        await link.start()
        await link._link.wait_for_state(LinkState.UP, timeout_s=10.0)
        for i in range(count):
            action = (Action.SHADOW_ONLY, Action.AUTOMATIC, Action.ENGAGE)[i % 3]  # ENGAGE: refused, no fix
            acked.clear()
            t0 = time.monotonic_ns()
            msg = mavlink2.MAVLink_command_long_message(1, 191, COMMAND_ID, 0, float(action), 0, 0, 0, 0, 0, 0)
            peer.send_raw(gcs.encode(msg))
            await asyncio.wait_for(acked.wait(), 5.0)
            latencies_ms.append((peer.messages("COMMAND_ACK")[-1].t_ns - t0) / 1e6)
            await asyncio.sleep(0.02)
    finally:
        await link.stop()
        await peer.stop()
    return {
        "acks": len(latencies_ms),
        "ack_ms_median": statistics.median(latencies_ms),
        "ack_ms_p99": _pct(latencies_ms, 0.99),
        "ack_ms_max": max(latencies_ms),
    }


def _niced_driver() -> str:
    """chromedriver (and so its browsers) at nice 19: on this one VM they stand for browsers on the
    operator's own machines, and must not take the daemon's CPU in the figures."""
    import test_ui_browser

    wrapper = Path(tempfile.mkdtemp(prefix="ui-bench-")) / "chromedriver"
    wrapper.write_text(f'#!/bin/sh\nexec nice -n 19 {test_ui_browser.CHROMEDRIVER} "$@"\n')
    wrapper.chmod(0o700)
    test_ui_browser.CHROMEDRIVER = str(wrapper)
    return str(wrapper)


def page_alone(loads: int) -> dict:
    """The page's own cost: first live state from the stand-in source of the server tests (no
    daemon on the loop), ``loads`` fresh navigations in one browser."""
    from test_ui_browser import _browser, _until
    from test_ui_server import Source

    from pbvs_companion.config.ui import UiConfig
    from pbvs_companion.ui.server import WebUi

    times: list[float] = []

    async def serve() -> None:
        ui = WebUi(Source(None), UiConfig(listen="127.0.0.1:0"))
        await ui.start()
        try:
            await asyncio.to_thread(navigate, ui.port)
        finally:
            await ui.stop()

    def navigate(port: int) -> None:
        driver = _browser()
        try:
            for _ in range(loads):
                driver.get(f"http://127.0.0.1:{port}/?n={len(times)}")
                times.append(_until(driver, "return window.pbvsPage.firstStateMs", "a live state"))
        finally:
            driver.quit()

    asyncio.run(serve())
    return {"loads": loads, "first_state_ms_median": statistics.median(times), "first_state_ms_max": max(times)}


def page(seconds: float, browsers: int, screenshot: Path | None) -> dict:
    from test_ui_browser import _browser, _until

    from pbvs_companion.sim.runner import SimOptions, run_simulation
    from pbvs_companion.sim.scenario import load_scenario, with_overrides

    results: dict = {}
    imu_times: list[float] = []

    def gap_ms(t0: float, t1: float) -> float:
        window = [t for t in imu_times if t0 <= t <= t1]
        return max((b - a) * 1e3 for a, b in itertools.pairwise(window)) if len(window) > 1 else float("nan")

    def watch(url: str) -> None:
        cpu0, wall0 = time.process_time(), time.monotonic()
        time.sleep(seconds)
        results["cpu_no_page_pct"] = 100.0 * (time.process_time() - cpu0) / (time.monotonic() - wall0)
        results["imu_gap_no_page_max_ms"] = gap_ms(wall0, time.monotonic())
        driver = _browser()
        try:
            t_nav = time.monotonic()
            driver.get(url)
            results["first_state_ms"] = _until(driver, "return window.pbvsPage.firstStateMs", "a live state")
            results["first_state_wall_ms"] = (time.monotonic() - t_nav) * 1e3
            warm = []
            for n in range(5):  # the operator's browser is warm: reloads, each to its first state
                driver.get(f"{url}?reload={n}")
                warm.append(_until(driver, "return window.pbvsPage.firstStateMs", "a live state"))
            results["first_state_warm_ms_median"] = statistics.median(warm)
            results["first_state_warm_ms_max"] = max(warm)
            time.sleep(2.0)  # past the first image and the page's own start
            cpu0, wall0 = time.process_time(), time.monotonic()
            states0 = driver.execute_script("return window.pbvsPage.lagsMs.length")
            time.sleep(seconds)
            results["cpu_one_page_pct"] = 100.0 * (time.process_time() - cpu0) / (time.monotonic() - wall0)
            states = driver.execute_script("return window.pbvsPage.lagsMs.length") - states0
            results["states_per_s"] = states / (time.monotonic() - wall0)
            lags = driver.execute_script("return window.pbvsPage.lagsMs")
            results["state_lag_ms_median"] = statistics.median(lags)
            results["state_lag_ms_p99"] = _pct(lags, 0.99)
            if screenshot is not None:
                driver.save_screenshot(str(screenshot))
            more = [_browser() for _ in range(browsers - 1)]
            try:
                for d in more:
                    d.get(url)
                t0 = time.monotonic()
                time.sleep(seconds)
                results[f"imu_gap_{browsers}_pages_max_ms"] = gap_ms(t0, time.monotonic())
            finally:
                for d in more:
                    d.quit()
        finally:
            driver.quit()

    state_ms: list[float] = []

    async def started(daemon, **_kw) -> bool:
        state = daemon.operator.state

        def timed_state() -> dict:
            t0 = time.perf_counter()
            try:
                return state()
            finally:
                state_ms.append((time.perf_counter() - t0) * 1e3)

        daemon.operator.state = timed_state
        on_imu = daemon.pipeline.on_imu
        daemon.pipeline.on_imu = lambda sample: (imu_times.append(time.monotonic()), on_imu(sample))[1]
        for _ in range(200):
            if daemon.operator.ui is not None:
                break
            await asyncio.sleep(0.05)
        await asyncio.to_thread(watch, f"http://127.0.0.1:{daemon.operator.ui.port}/")
        return True

    scenario = with_overrides(load_scenario("paper-field"), duration_s=min(3600.0, 4 * seconds + 60.0))
    run_simulation(
        SimOptions(
            scenario=scenario,
            realtime=True,
            base_config={"version": 1, "ui": {"listen": "127.0.0.1:0"}},
            hooks={"started": started},
        )
    )
    results["cpu_added_by_one_page_pct"] = results["cpu_one_page_pct"] - results["cpu_no_page_pct"]
    # The page's work on the daemon's loop: building one state (JSON and sends come on top).
    results["state_build_ms_median"] = statistics.median(state_ms)
    results["state_build_ms_p99"] = _pct(state_ms, 0.99)
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--browsers", type=int, default=3)
    parser.add_argument("--screenshot", type=Path)
    args = parser.parse_args()
    out = {"load_average": os.getloadavg()[0]}
    out["mavlink"] = asyncio.run(mavlink_acks(60))
    _niced_driver()
    out["page_alone"] = page_alone(10)
    out["page"] = page(args.seconds, args.browsers, args.screenshot)
    out["load_average_after"] = os.getloadavg()[0]
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

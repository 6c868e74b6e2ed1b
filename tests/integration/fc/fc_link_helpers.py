"""Shared helpers for the FC link integration tests (link + autopilot test peer over loopback)."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import replace

from async_support import wait_for  # noqa: F401  (the FC tests import it from here)

from pbvs_companion.config.fc import FcConfig
from pbvs_companion.fc import FcLink
from pbvs_companion.fc.encoders import offset_position
from pbvs_companion.messages import PositionEstimate
from pbvs_companion.sim.fc_peer import AutopilotPeer

TRUTH = (-35.363261, 149.165230, 584.0)


def fast_config(endpoint: str, **output) -> FcConfig:
    """Short dwell/timeout settings so the tests run in seconds (the logic is the same)."""
    out = {"rate_hz": 20.0, "handover": {"blend_s": 1.0}}
    out.update(output)
    return FcConfig.model_validate(
        {
            "endpoint": endpoint,
            "link_timeout_s": 2.0,
            "reconnect_backoff_max_s": 0.5,
            "gnss": {"engage_dwell_s": 0.2, "min_dwell_s": 0.5, "release_dwell_s": 0.6, "gnss_timeout_s": 1.0},
            "output": out,
            "streams": {"gps_raw_int_hz": 20.0, "global_position_int_hz": 20.0, "system_time_hz": 5.0},
        }
    )


def estimate(t_ns: int, d_north_m: float = 0.0, d_east_m: float = 0.0, **kw) -> PositionEstimate:
    lat, lon = offset_position(TRUTH[0], TRUTH[1], d_north_m, d_east_m)
    base = PositionEstimate(t_ns, lat, lon, TRUTH[2] + 2.0, (0.0, 0.0, 0.0), (0.49, 0.0, 0.0, 0.36), 0.8, 0.2, 1, True)
    return replace(base, **kw)


@contextlib.asynccontextmanager
async def feeding(link: FcLink, make: Callable[[int], PositionEstimate], period_s: float = 0.05) -> AsyncIterator[None]:
    """Submit a fresh estimate every ``period_s`` while the block runs."""

    async def feed() -> None:
        while True:
            link.submit(make(time.monotonic_ns()))
            await asyncio.sleep(period_s)

    task = asyncio.create_task(feed(), name="test-feeder")
    try:
        yield
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


@contextlib.asynccontextmanager
async def link_and_peer(peer: AutopilotPeer, endpoint_kind: str = "udpout", **output) -> AsyncIterator[FcLink]:
    await peer.start()
    link = FcLink(fast_config(f"{endpoint_kind}:127.0.0.1:{peer.port}", **output))
    peer.set_truth(*TRUTH)
    try:
        await link.start()
        yield link
    finally:
        await link.stop()
        await peer.stop()

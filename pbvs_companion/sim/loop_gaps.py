"""How long the event loop went without turning: for the tests and benches that show a camera or a
link never blocks the loop (tests/integration/camera, tools/camera_bench.py)."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

from pbvs_companion.reconnect import cancel_and_await


async def _sample(gaps: list[float], period_s: float) -> None:
    loop = asyncio.get_running_loop()
    last = loop.time()
    while True:
        await asyncio.sleep(period_s)
        now = loop.time()
        gaps.append(now - last)
        last = now


@contextlib.asynccontextmanager
async def loop_gaps(period_s: float = 0.005) -> AsyncIterator[list[float]]:
    """Inside the block, the list fills with the times (s) between wake-ups of a task sleeping
    ``period_s``: anything that blocks the loop shows as a gap far above ``period_s``. Clear the
    list (``del gaps[:]``) to start a new measurement."""
    gaps: list[float] = []
    task = asyncio.create_task(_sample(gaps, period_s), name="loop-gaps")
    try:
        yield gaps
    finally:
        await cancel_and_await(task)

"""Async helpers shared across the test directories (tests/ is on sys.path through its conftest)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

import pytest


async def wait_for(cond: Callable[[], bool], timeout_s: float = 5.0, what: str = "condition") -> None:
    """Poll ``cond`` until true; fail with ``what`` after ``timeout_s`` (generous: loaded 2-core CI)."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.02)


async def health_after(source: Any, seconds: float) -> Any:
    """Start ``source`` (a link), let it run ``seconds``, stop it; its health just before the stop."""
    await source.start()
    try:
        await asyncio.sleep(seconds)
        return source.health()
    finally:
        await source.stop()


async def first_frames(source: Any, count: int, timeout_s: float = 5.0) -> tuple[list[Any], Any]:
    """Start ``source`` (a frame source), take its first ``count`` frames (``timeout_s`` each) and
    stop it; the frames and its health just before the stop."""
    await source.start()
    try:
        frames = [await asyncio.wait_for(source.next_frame(), timeout_s) for _ in range(count)]
        return frames, source.health()
    finally:
        await source.stop()

"""The camera and vision threads make themselves nicer than the event loop by daemon.worker_nice,
and the threads they start (FFmpeg's decoders, OpenCV's pool) inherit it (daemon/priority.py)."""

from __future__ import annotations

import asyncio
import os
import threading
from pathlib import Path

import pytest

from pbvs_companion.config import load_config
from pbvs_companion.daemon import priority

SHIPPED = Path(__file__).resolve().parents[3] / "config" / "pbvs.toml"


def _nice() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def _in_thread(body) -> object:
    out: list[object] = []
    thread = threading.Thread(target=lambda: out.append(body()))
    thread.start()
    thread.join()
    return out[0]


@pytest.fixture(autouse=True)
def _increment_reset():
    yield
    priority.set_worker_nice(0)


def test_a_worker_is_nicer_by_the_increment_and_its_own_threads_inherit_it() -> None:
    base = _nice()
    if base + 3 > 19:
        pytest.skip("already at the lowest priority")
    priority.set_worker_nice(3)

    def worker() -> tuple[int, int]:
        mine = priority.lower_this_thread()
        return mine, _in_thread(_nice)  # a thread it starts, as FFmpeg starts its decoders

    mine, child = _in_thread(worker)
    assert mine == base + 3
    assert child == base + 3
    assert _nice() == base  # the event loop's thread keeps its own


def test_no_increment_leaves_a_worker_as_it_started() -> None:
    base = _nice()
    priority.set_worker_nice(0)
    assert _in_thread(priority.lower_this_thread) == base


@pytest.mark.parametrize("worker_nice", [0, 2])
def test_the_daemon_s_vision_thread_takes_the_configured_niceness(daemon_without_devices, worker_nice) -> None:
    base = _nice()
    if base + worker_nice > 19:
        pytest.skip("already at the lowest priority")
    config = load_config(SHIPPED)
    config = config.model_copy(update={"daemon": config.daemon.model_copy(update={"worker_nice": worker_nice})})
    daemon = daemon_without_devices(config)

    async def main() -> int:
        await daemon.start()
        try:
            return await asyncio.get_running_loop().run_in_executor(daemon._vision_pool, _nice)
        finally:
            await daemon.stop()

    assert asyncio.run(main()) == base + worker_nice
    assert _nice() == base


def test_the_camera_thread_opens_its_reader_at_the_configured_niceness() -> None:
    """The reader is opened in the camera thread after it lowered itself: FFmpeg's threads inherit."""
    from pbvs_companion.daemon.sources.base import CaptureSource, SourceError

    base = _nice()
    if base + 2 > 19:
        pytest.skip("already at the lowest priority")
    priority.set_worker_nice(2)
    seen: list[int] = []
    opened = threading.Event()

    def opener():
        seen.append(_nice())
        opened.set()
        raise SourceError("no camera here")

    source = CaptureSource("scripted", opener, backoff_max_s=0.05, latency_ms=0.0)

    async def main() -> None:
        await source.start()
        try:
            await asyncio.get_running_loop().run_in_executor(None, opened.wait, 5.0)
        finally:
            await source.stop()

    asyncio.run(main())
    assert seen
    assert seen[0] == base + 2


def test_a_system_that_refuses_the_priority_is_warned_of_and_the_thread_goes_on(monkeypatch, caplog) -> None:
    def refuse(*args) -> None:
        raise PermissionError(1, "Operation not permitted")  # systemd's SystemCallFilter=~@resources

    monkeypatch.setattr(os, "setpriority", refuse)
    priority.set_worker_nice(5)
    with caplog.at_level("WARNING", logger="pbvs_companion.daemon.priority"):
        assert priority.lower_this_thread() == 0
    assert "priority unchanged" in caplog.text

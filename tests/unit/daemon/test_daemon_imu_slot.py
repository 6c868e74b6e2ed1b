"""A frame's estimation stage waits for the next IMU sample's handling, so that the sample after
it does not wait behind the stage (daemon/app.py, docs/performance.md), and never waits long."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest

from pbvs_companion import clock
from pbvs_companion.config import load_config
from pbvs_companion.daemon import app
from pbvs_companion.daemon.app import Daemon
from pbvs_companion.messages import ImuSample

SHIPPED = Path(__file__).resolve().parents[3] / "config" / "pbvs.toml"


@pytest.fixture(scope="module")
def daemon():
    return Daemon(load_config(SHIPPED))


def _imu():
    return ImuSample(clock.monotonic_ns(), (0.0, 0.0, 9.81), (0.0, 0.0, 0.0), (20.0, 0.0, 40.0), 25.0)


def test_no_wait_without_an_imu_stream_or_right_after_a_sample(daemon):
    async def main():
        daemon._imu_handled_ns = None  # an off-the-shelf gimbal: no ImuSample ever
        await asyncio.wait_for(daemon._between_imu_samples(), 0.5)
        daemon._on_gimbal_message(_imu())  # handled just now: the stage fits before the next
        assert daemon._imu_handled_ns is not None
        await asyncio.wait_for(daemon._between_imu_samples(), 0.5)
        assert daemon._imu_waiter is None

    asyncio.run(main())


def test_the_stage_starts_after_the_next_sample_is_handled(daemon, monkeypatch):
    monkeypatch.setattr(app, "_IMU_SLOT_WAIT_NS", 10 * clock.NS_PER_S)  # no timeout within the test

    async def main():
        daemon._imu_handled_ns = clock.monotonic_ns() - 3_000_000  # mid-way between two samples
        waiting = asyncio.ensure_future(daemon._between_imu_samples())
        for _ in range(3):
            await asyncio.sleep(0)
        assert not waiting.done()
        daemon._on_gimbal_message(_imu())
        await asyncio.wait_for(waiting, 1.0)
        assert daemon._imu_waiter is None

    asyncio.run(main())


def test_a_stream_that_stops_holds_the_stage_at_most_the_slot_wait(daemon, monkeypatch):
    monkeypatch.setattr(app, "_IMU_SLOT_WAIT_NS", 50_000_000)

    async def main():
        daemon._imu_handled_ns = clock.monotonic_ns() - 3_000_000
        t0 = time.monotonic()
        await asyncio.wait_for(daemon._between_imu_samples(), 2.0)
        assert time.monotonic() - t0 >= 0.045
        assert daemon._imu_waiter is None

    asyncio.run(main())

"""A peer that sends garbage among good frames: the link stays up, counts it, logs at a rate limit."""

from __future__ import annotations

import asyncio
import logging
import math
import os
import random
import tty

import pytest

from pbvs_companion.config.gimbal import Stm32Config
from pbvs_companion.errors import InputError
from pbvs_companion.gimbal import protocol as p
from pbvs_companion.gimbal.link import GimbalLink, LinkState
from pbvs_companion.messages import ImuSample, RateCommand

pytestmark = pytest.mark.integration


async def test_garbage_is_counted_logged_at_rate_limit_and_link_stays_up(caplog: pytest.LogCaptureFixture) -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    link = GimbalLink(Stm32Config(serial_url=os.ttyname(slave)))
    rng = random.Random(5)
    enc = p.Encoder()
    states: set[LinkState] = set()
    sent_good = 0
    caplog.set_level(logging.WARNING, logger="pbvs_companion.gimbal.link")
    await link.start()
    try:
        assert await link.wait_for_state(LinkState.WAITING, LinkState.UP, timeout_s=5.0)
        for i in range(500):  # 2.5 s at 200 Hz
            good = enc.encode(p.WireImu(i * 5000, (0.0, 0.0, 9.8), (0.0, 0.0, 0.0), (30.0, 0.0, 30.0), 30.0))
            chunk = good
            if i % 3 == 0:
                bad = bytearray(enc.encode(p.WireBaro(i * 5000, 1e5, 20.0)))
                bad[8] ^= 0x10  # CRC failure
                chunk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 30))) + bytes(bad) + good
            if i % 50 == 7:
                chunk += p.frame(0x7D, b"\x01\x02")  # unknown id
            os.write(master, chunk)
            sent_good += 1
            await asyncio.sleep(0.005)
            if i > 20:
                states.add(link.state)
        await asyncio.sleep(0.1)
        health = link.health()
        got = 0
        while (msg := link.get_nowait()) is not None:
            got += isinstance(msg, ImuSample)
    finally:
        await link.stop()
        os.close(master)
        os.close(slave)
    assert states == {LinkState.UP}
    assert health.connects == 1
    assert got == sent_good
    assert health.counters.crc_errors >= 150
    assert health.counters.unknown_ids == 10
    assert health.counters.resyncs > 0
    warnings = [r for r in caplog.records if "bad frame" in r.getMessage()]
    # 2.5 s of bad frames: one summary a second (plus the first), never one per frame.
    assert 1 <= len(warnings) <= 4, [r.getMessage() for r in warnings]


async def test_silence_marks_stale_then_up_again_and_bad_commands_raise() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    link = GimbalLink(Stm32Config(serial_url=os.ttyname(slave), link_timeout_ms=200.0))
    enc = p.Encoder()

    async def burst(n: int, start: int) -> None:
        for i in range(start, start + n):
            os.write(master, enc.encode(p.WireJoints(i * 5000, 0.0, 0.0, 0.0)))
            await asyncio.sleep(0.005)

    await link.start()
    try:
        assert await link.wait_for_state(LinkState.WAITING, timeout_s=5.0)
        await burst(40, 0)
        assert link.state is LinkState.UP
        assert await link.wait_for_state(LinkState.STALE, timeout_s=0.5)
        assert link.health().connects == 1  # silence alone does not reopen before reopen_after_silence_s
        await burst(5, 40)
        assert link.state is LinkState.UP
        with pytest.raises(InputError):
            link.send(RateCommand(math.nan, 0.0))
        assert link.send(RateCommand(0.1, 0.0))
        await asyncio.sleep(0.05)
        sent = os.read(master, 100)
        assert p.Decoder().feed(sent) == [RateCommand(0.10000000149011612, 0.0, 0.0)]
    finally:
        await link.stop()
        os.close(master)
        os.close(slave)


async def test_impossible_sensor_values_are_refused_counted_and_never_delivered() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    link = GimbalLink(Stm32Config(serial_url=os.ttyname(slave)))
    enc = p.Encoder()
    # CRC-valid and finite (the decoder refuses non-finite values itself), but no sensor reads so.
    impossible = [
        p.WireImu(0, (0.0, 0.0, 9.8), (50.0, 0.0, 0.0), (30.0, 0.0, 30.0), 30.0),
        p.WireImu(0, (0.0, 0.0, 20 * 9.81), (0.0, 0.0, 0.0), (30.0, 0.0, 30.0), 30.0),
        p.WireImu(0, (0.0, 0.0, 9.8), (0.0, 0.0, 0.0), (30.0, 5000.0, 30.0), 30.0),
        p.WireBaro(0, 0.0, 20.0),
    ]
    states: set[LinkState] = set()
    await link.start()
    try:
        assert await link.wait_for_state(LinkState.WAITING, LinkState.UP, timeout_s=5.0)
        for i in range(400):  # 2 s at 200 Hz, every other sample one that cannot be
            t_us = i * 5000
            chunk = enc.encode(p.WireImu(t_us, (0.0, 0.0, 9.8), (0.0, 0.0, 0.01), (30.0, 0.0, 30.0), 30.0))
            if i % 2:
                bad = impossible[(i // 2) % len(impossible)]
                chunk += enc.encode(type(bad)(t_us + 1000, *[getattr(bad, f) for f in bad.__slots__[1:]]))
            os.write(master, chunk)
            await asyncio.sleep(0.005)
            if i > 20:
                states.add(link.state)
        await asyncio.sleep(0.1)
        health = link.health()
        delivered = []
        while (msg := link.get_nowait()) is not None:
            delivered.append(msg)
    finally:
        await link.stop()
        os.close(master)
        os.close(slave)
    assert states == {LinkState.UP}
    assert [type(m) for m in delivered] == [ImuSample] * 400
    assert all(m.gyro_rad_s == (0.0, 0.0, 0.009999999776482582) and m.accel_m_s2[2] < 10 for m in delivered)
    assert dict(health.refused) == {
        "imu.gyro: out of range": 50,
        "imu.accel: out of range": 50,
        "imu.mag: out of range": 50,
        "baro.pressure: out of range": 50,
    }
    assert health.connects == 1

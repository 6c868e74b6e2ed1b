"""SiyiGimbal against the SIYI emulator over 127.0.0.1 (and a pty): identification, the attitude
stream and its polling fallback, rate-command signs and saturation, restart, faults."""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import AsyncIterator, Callable

import pytest

from pbvs_companion.config.gimbal import SiyiConfig
from pbvs_companion.gimbal import siyi
from pbvs_companion.gimbal.siyi_link import SiyiGimbal
from pbvs_companion.messages import GimbalAttitude, RateCommand
from pbvs_companion.reconnect import LinkState
from pbvs_companion.sim.siyi_emulator import SiyiEmulator, SiyiEmulatorCore

pytestmark = pytest.mark.integration

ZT30_ID = b"7A12345678\x00\x00"
UNKNOWN_ID = b"9912345678\x00\x00"


async def _until(predicate: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    async with asyncio.timeout(timeout_s):
        while not predicate():  # noqa: ASYNC110 - health is polled, it has no event
            await asyncio.sleep(0.01)
    return True


class Rig:
    def __init__(self, emulator: SiyiEmulator, gimbal: SiyiGimbal, samples: list[GimbalAttitude]) -> None:
        self.emulator = emulator
        self.gimbal = gimbal
        self.samples = samples

    @property
    def core(self) -> SiyiEmulatorCore:
        assert self.emulator.core is not None
        return self.emulator.core


async def _rig(emulator: SiyiEmulator, **config: object) -> Rig:
    url = await emulator.start()
    samples: list[GimbalAttitude] = []
    gimbal = SiyiGimbal(SiyiConfig(url=url, **config), on_message=samples.append)  # type: ignore[arg-type]
    await gimbal.start()
    return Rig(emulator, gimbal, samples)


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    r = await _rig(SiyiEmulator(), attitude_rate_hz=50.0, link_timeout_s=0.3)
    try:
        yield r
    finally:
        await r.gimbal.stop()
        await r.emulator.stop()


async def test_identifies_the_model_and_streams_attitude_at_the_asked_rate(rig: Rig) -> None:
    assert await rig.gimbal.wait_for_state(LinkState.UP, timeout_s=5.0)
    await asyncio.sleep(1.5)
    health = rig.gimbal.health()
    assert health.model == "A8 mini"
    assert health.hardware_id == "7300000000"
    assert health.firmware == "camera 0.3.1, gimbal 0.2.8"
    assert health.attitude_source == "stream"
    assert rig.core.stream_rate_hz == 50.0
    assert 35.0 <= health.attitude_rate_hz <= 60.0
    assert rig.core.motion_mode == siyi.PhotoFunction.FOLLOW_MODE
    # Once the stream is confirmed the link stops polling.
    polls = rig.core.counters.attitude_replies
    await asyncio.sleep(0.5)
    assert rig.core.counters.attitude_replies == polls
    # The emulator starts at joint pitch -45 deg; the host sees it in its own conventions.
    last = rig.samples[-1]
    assert (last.tilt_frame, last.yaw_frame) == ("horizon", "vehicle")
    assert math.degrees(last.pitch_rad) == pytest.approx(-45.0, abs=0.06)
    stamps = [s.t_ns for s in rig.samples]
    assert stamps == sorted(stamps)
    assert len(set(stamps)) == len(stamps)


async def test_rate_commands_move_the_gimbal_the_right_way(rig: Rig) -> None:
    assert await rig.gimbal.wait_for_state(LinkState.UP, timeout_s=5.0)
    yaw0 = float(rig.core.dynamics.angles_rad[0])
    pitch0 = float(rig.core.dynamics.angles_rad[1])
    reported0 = rig.samples[-1]
    rate = math.radians(30.0)
    for _ in range(25):  # 0.5 s of right and up
        assert rig.gimbal.send(RateCommand(yaw_rate_rad_s=rate, pitch_rate_rad_s=rate))
        await asyncio.sleep(0.02)
    assert rig.core.rotation == (33, 33)  # 30 / 90 deg/s of full scale
    yaw1 = float(rig.core.dynamics.angles_rad[0])
    pitch1 = float(rig.core.dynamics.angles_rad[1])
    # Joint yaw right-positive and pitch up-positive on the plant, and the same in what we read.
    assert math.degrees(yaw1 - yaw0) == pytest.approx(15.0, abs=4.0)
    assert math.degrees(pitch1 - pitch0) == pytest.approx(15.0, abs=4.0)
    reported1 = rig.samples[-1]
    assert math.degrees(reported1.yaw_rad - reported0.yaw_rad) > 10.0
    assert math.degrees(reported1.pitch_rad - reported0.pitch_rad) > 10.0
    assert reported1.yaw_rate_rad_s is not None
    assert reported1.yaw_rate_rad_s > 0.0
    # A silent daemon: the watchdog stops the gimbal (a real SIYI would turn on for ever).
    assert await _until(lambda: rig.core.rotation == (0, 0), timeout_s=2.0)
    assert rig.gimbal.health().command_timeouts == 1


async def test_rate_commands_are_saturated_never_outside_the_range(rig: Rig) -> None:
    assert await rig.gimbal.wait_for_state(LinkState.UP, timeout_s=5.0)
    seen: set[tuple[int, int]] = set()
    for yaw, pitch in ((1e9, -1e9), (-math.inf, math.inf), (math.nan, 0.5), (-3.0, 1e-9)):
        assert rig.gimbal.send(RateCommand(yaw, pitch))
        await asyncio.sleep(0.03)
        seen.add(rig.core.rotation)
    assert seen == {(100, -100), (-100, 100), (0, 32), (-100, 0)}
    assert all(abs(v) <= 100 for pair in seen for v in pair)
    assert rig.gimbal.health().rate_commands_saturated == 4


async def test_polls_at_the_asked_rate_when_the_model_does_not_stream() -> None:
    r = await _rig(SiyiEmulator(accepts_stream=False), attitude_rate_hz=30.0)
    try:
        assert await r.gimbal.wait_for_state(LinkState.UP, timeout_s=5.0)
        assert await _until(lambda: r.gimbal.health().last_error is not None, timeout_s=6.0)
        await asyncio.sleep(1.0)
        health = r.gimbal.health()
        assert health.attitude_source == "poll"
        assert "0x25" in (health.last_error or "")
        assert 24.0 <= health.attitude_rate_hz <= 36.0  # asked 30 Hz; the issue asks >= 20
        assert health.state is LinkState.UP
    finally:
        await r.gimbal.stop()
        await r.emulator.stop()


async def test_unknown_hardware_id_conservative_defaults(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="pbvs_companion.gimbal.siyi_link")
    r = await _rig(SiyiEmulator(hardware_id=UNKNOWN_ID), attitude_rate_hz=50.0)
    try:
        assert await r.gimbal.wait_for_state(LinkState.UP, timeout_s=5.0)
        await asyncio.sleep(0.5)
        health = r.gimbal.health()
        assert health.model == "unknown"
        assert health.attitude_source == "poll"  # no stream trusted
        assert health.max_rate_deg_s == 90.0
        assert "not a SIYI model" in (health.last_error or "")
        assert not r.gimbal.send_vehicle_attitude(1000, 0.0, 0.0, 0.0)
        assert r.gimbal.send(RateCommand(10.0, 10.0))
        await asyncio.sleep(0.05)
        assert r.core.rotation == (100, 100)
        lines = [rec.getMessage() for rec in caplog.records if "not a SIYI model" in rec.getMessage()]
        assert len(lines) == 1
    finally:
        await r.gimbal.stop()
        await r.emulator.stop()


async def test_vehicle_attitude_reaches_the_gimbal(rig: Rig) -> None:
    assert await rig.gimbal.wait_for_state(LinkState.UP, timeout_s=5.0)
    assert await _until(lambda: rig.gimbal.model is not None)
    assert rig.gimbal.send_vehicle_attitude(4321, 0.1, -0.2, 1.5, (0.01, 0.02, 0.03))
    assert not rig.gimbal.send_vehicle_attitude(4322, math.nan, 0.0, 0.0)
    assert await _until(lambda: rig.core.last_vehicle_attitude is not None, timeout_s=2.0)
    got = rig.core.last_vehicle_attitude
    assert got is not None
    assert got.time_boot_ms == 4321
    assert got.yaw_rad == pytest.approx(1.5)
    assert got.pitch_rad == pytest.approx(-0.2)


async def test_reconnects_and_identifies_again_after_the_gimbal_restarts() -> None:
    # The suite's leak check runs before fixture teardown: everything this test starts, it stops.
    r = await _rig(SiyiEmulator(), attitude_rate_hz=50.0, link_timeout_s=0.3)
    try:
        assert await r.gimbal.wait_for_state(LinkState.UP, timeout_s=5.0)
        port = r.emulator.port
        await r.emulator.stop()
        assert await r.gimbal.wait_for_state(LinkState.STALE, LinkState.DOWN, timeout_s=3.0)
        # Another gimbal on the same address.
        r.emulator = SiyiEmulator(port=port, hardware_id=ZT30_ID)
        await r.emulator.start()
        assert await r.gimbal.wait_for_state(LinkState.UP, timeout_s=8.0)
        assert await _until(lambda: r.gimbal.health().model == "ZT30", timeout_s=3.0)
        assert await _until(lambda: r.gimbal.health().attitude_source == "stream", timeout_s=3.0)
        assert r.core.stream_rate_hz == 50.0
    finally:
        await r.gimbal.stop()
        await r.emulator.stop()


@pytest.mark.parametrize(
    ("fault", "reason"),
    [("silent", "no answer"), ("garbage", "garbage bytes"), ("bad_crc", "CRC errors")],
)
async def test_faults_give_a_clear_status_and_the_link_recovers(rig: Rig, fault: str, reason: str) -> None:
    assert await rig.gimbal.wait_for_state(LinkState.UP, timeout_s=5.0)
    rig.emulator.set_fault(fault)  # type: ignore[arg-type]
    assert await rig.gimbal.wait_for_state(LinkState.STALE, timeout_s=2.0)
    assert await _until(lambda: reason in (rig.gimbal.health().last_error or ""), timeout_s=3.0)
    health = rig.gimbal.health()
    if fault == "bad_crc":
        assert health.counters.crc_errors > 0
    if fault == "garbage":
        assert health.counters.garbage_bytes > 0
    # Rate commands are refused by nobody and stay in range while the gimbal is sick.
    assert rig.gimbal.send(RateCommand(50.0, -50.0)) or rig.gimbal.state is LinkState.DOWN
    rig.emulator.set_fault(None)
    assert await rig.gimbal.wait_for_state(LinkState.UP, timeout_s=8.0)
    assert rig.core.rotation[0] in (0, 100)
    assert rig.core.rotation[1] in (0, -100)


async def test_serial_transport_over_a_pty() -> None:
    r = await _rig(SiyiEmulator(pty=True), attitude_rate_hz=50.0)
    try:
        assert r.gimbal.endpoint.kind == "serial"
        assert await r.gimbal.wait_for_state(LinkState.UP, timeout_s=5.0)
        assert await _until(lambda: r.gimbal.health().attitude_source == "stream", timeout_s=3.0)
        assert r.gimbal.health().model == "A8 mini"
        assert r.gimbal.send(RateCommand(0.0, -math.radians(45.0)))
        await asyncio.sleep(0.05)
        assert r.core.rotation == (0, -50)
    finally:
        await r.gimbal.stop()
        await r.emulator.stop()


async def test_a_gimbal_that_never_answers_is_reopened_with_backoff_never_up() -> None:
    emulator = SiyiEmulator()
    url = await emulator.start()
    emulator.set_fault("silent")
    gimbal = SiyiGimbal(SiyiConfig(url=url, link_timeout_s=0.3, reconnect_backoff_min_s=0.2))
    states: set[LinkState] = set()
    await gimbal.start()
    try:
        async with asyncio.timeout(6.0):
            while gimbal.health().disconnects < 1:
                states.add(gimbal.state)
                await asyncio.sleep(0.01)
        health = gimbal.health()
        assert LinkState.UP not in states
        assert health.connects == 0
        assert health.model == "unknown"  # gave up waiting for a hardware id
        assert "reopening" in (health.last_error or "") or "no answer" in (health.last_error or "")
        assert health.tx_frames > 20  # it kept asking
    finally:
        await gimbal.stop()
        await emulator.stop()

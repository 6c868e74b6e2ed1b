"""The gimbal link against the emulator over real ptys and loopback TCP."""

from __future__ import annotations

import asyncio
import gc
import itertools
import math
import time
from pathlib import Path

import pytest

from pbvs_companion.config.gimbal import GimbalEmulatorConfig, Stm32Config
from pbvs_companion.gimbal.link import GimbalLink, LinkState
from pbvs_companion.gimbal.protocol import GimbalMode, SetMode
from pbvs_companion.messages import AngleCommand, BaroSample, GimbalStatus, ImuSample, JointAngles, RateCommand
from pbvs_companion.sim.gimbal_emulator import GimbalEmulator

pytestmark = pytest.mark.integration


def _config(url: str, **emulator: object) -> Stm32Config:
    return Stm32Config(
        serial_url=url,
        reconnect_backoff_min_s=0.05,
        reconnect_backoff_max_s=0.4,
        emulator=GimbalEmulatorConfig(seed=1, **emulator),  # type: ignore[arg-type]
    )


async def test_ten_seconds_at_200hz_no_loss_monotonic_and_synced(tmp_path: Path) -> None:
    link_path = tmp_path / "gimbal0"
    # MCU clock 4 s before its 32-bit wrap and 100 ppm fast: the wrap happens mid-test.
    cfg = _config(str(link_path), mcu_clock_start_us=2**32 - 4_000_000, mcu_clock_drift_ppm=100.0)
    emulator = GimbalEmulator(cfg, pty_link=link_path)
    await emulator.start()
    link = GimbalLink(cfg)
    await link.start()
    try:
        assert await link.wait_for_state(LinkState.UP, timeout_s=5.0)
        imu: list[ImuSample] = []
        kinds: set[type] = set()
        t_end = time.monotonic() + 10.0
        async for msg in link.messages():
            kinds.add(type(msg))
            if isinstance(msg, ImuSample):
                imu.append(msg)
            if time.monotonic() >= t_end:
                break
        health = link.health()
    finally:
        await link.stop()
        await emulator.stop()
    assert {ImuSample, BaroSample, JointAngles, GimbalStatus} <= kinds
    # Loss: the samples the MCU stamped over the span against those that arrived.
    span_ns = imu[-1].t_ns - imu[0].t_ns
    expected = round(span_ns / 5e6) + 1
    loss = 1.0 - len(imu) / expected
    assert expected > 1900
    assert loss < 0.001, (len(imu), expected, health.counters)
    steps = [b.t_ns - a.t_ns for a, b in itertools.pairwise(imu)]
    assert min(steps) > 0
    assert health.counters.bad_frames == 0
    assert health.counters.seq_lost == 0
    assert health.clock.synced
    # Static level mount, camera pitched 45 deg down: gravity is split between camera y and z.
    ax, ay, az = imu[-1].accel_m_s2
    assert math.hypot(ax, ay, az) == pytest.approx(9.80665, abs=0.1)
    assert ay == pytest.approx(-9.80665 * math.cos(math.radians(45)), abs=0.1) or ay == pytest.approx(
        9.80665 * math.cos(math.radians(45)), abs=0.1
    )


async def test_host_time_matches_emulator_truth(tmp_path: Path) -> None:
    cfg = _config("unset", mcu_clock_start_us=123_456_789, mcu_clock_drift_ppm=-80.0)
    emulator = GimbalEmulator(cfg)
    url = await emulator.start()
    link = GimbalLink(cfg.model_copy(update={"serial_url": url}))
    got: list[int] = []
    await link.start()
    try:
        assert await link.wait_for_state(LinkState.UP, timeout_s=5.0)
        t_end = time.monotonic() + 6.0
        async for msg in link.messages():
            if isinstance(msg, JointAngles):
                got.append(msg.t_ns)
            if time.monotonic() >= t_end:
                break
        core = emulator.core
        assert core is not None
        # The emulator emits samples on a fixed grid from its start: the error against that grid.
        period = round(1e9 / cfg.emulator.joint_rate_hz)
        start = core.host_ns_of_mcu(cfg.emulator.mcu_clock_start_us)
        late = [t for t in got if t - start > 5e9]
        errors = [abs((t - start) - round((t - start) / period) * period) for t in late]
    finally:
        await link.stop()
        await emulator.stop()
    assert len(late) > 50
    # Event-loop scheduling on a loaded 2-core machine dominates; the clock itself is << 1 ms.
    assert max(errors) < 2e6, max(errors)


async def test_emulator_killed_link_down_then_recovers(tmp_path: Path) -> None:
    link_path = tmp_path / "gimbal0"
    cfg = _config(str(link_path))
    loop_errors: list[dict[str, object]] = []
    asyncio.get_running_loop().set_exception_handler(lambda _loop, context: loop_errors.append(context))
    emulator = GimbalEmulator(cfg, pty_link=link_path)
    await emulator.start()
    link = GimbalLink(cfg)
    await link.start()
    try:
        assert await link.wait_for_state(LinkState.UP, timeout_s=5.0)
        await emulator.stop()
        t0 = time.monotonic()
        assert await link.wait_for_state(LinkState.DOWN, LinkState.STALE, LinkState.CONNECTING, timeout_s=2.0)
        down_after_s = time.monotonic() - t0
        assert down_after_s < 0.5
        assert not link.health().up
        await asyncio.sleep(0.6)  # a few failed reopen attempts while the device is gone
        assert link.state is not LinkState.UP
        emulator = GimbalEmulator(cfg, pty_link=link_path)
        await emulator.start()
        assert await link.wait_for_state(LinkState.UP, timeout_s=3.0)
        before = link.health().counters.frames_ok
        await asyncio.sleep(0.3)
        health = link.health()
        assert health.counters.frames_ok > before + 40
        assert health.connects >= 2
        assert health.last_sample_age_s < 0.1
    finally:
        await link.stop()
        await emulator.stop()
    assert link.state is LinkState.STOPPED
    # No exception may escape into the loop, not even from the serial library's closing tasks.
    gc.collect()
    await asyncio.sleep(0)
    assert loop_errors == []


async def test_link_over_tcp_and_commands_move_the_gimbal() -> None:
    cfg = _config("unset")
    emulator = GimbalEmulator(cfg, tcp_port=0)
    url = await emulator.start()
    assert url.startswith("socket://127.0.0.1:")
    link = GimbalLink(cfg.model_copy(update={"serial_url": url}))
    await link.start()
    try:
        assert await link.wait_for_state(LinkState.UP, timeout_s=5.0)
        for _ in range(20):
            assert link.send(RateCommand(math.radians(30.0), 0.0))
            await asyncio.sleep(0.025)
        core = emulator.core
        assert core is not None
        assert core.mode == GimbalMode.RATE
        yaw = float(core.dynamics.angles_rad[0])
        # 0.5 s at 30 deg/s, less the 40 ms lag: about 13.8 deg.
        assert math.degrees(yaw) == pytest.approx(13.8, abs=3.0)
        # No more commands: the gimbal must hold still after the 200 ms timeout.
        await asyncio.sleep(0.5)
        assert core.mode == GimbalMode.HOLD
        held = float(core.dynamics.angles_rad[0])
        await asyncio.sleep(0.2)
        assert float(core.dynamics.angles_rad[0]) == pytest.approx(held, abs=1e-4)
        assert link.send(AngleCommand(0.0, math.radians(-30.0)))
        await asyncio.sleep(1.0)
        assert math.degrees(float(core.dynamics.angles_rad[1])) == pytest.approx(-30.0, abs=1.0)
        assert link.send(SetMode(GimbalMode.OFF))
        await asyncio.sleep(0.2)
        status = [m for m in _drain(link) if isinstance(m, GimbalStatus)]
        assert status[-1].mode == GimbalMode.OFF
    finally:
        await link.stop()
        await emulator.stop()


def _drain(link: GimbalLink) -> list[object]:
    out = []
    while (msg := link.get_nowait()) is not None:
        out.append(msg)
    return out


async def test_open_failure_backs_off_and_never_raises(tmp_path: Path) -> None:
    cfg = _config(str(tmp_path / "missing"))
    link = GimbalLink(cfg)
    await link.start()
    await asyncio.sleep(0.5)
    health = link.health()
    await link.stop()
    assert health.state in (LinkState.DOWN, LinkState.CONNECTING)
    assert health.connects == 0
    assert health.last_error is not None
    assert "missing" in health.last_error
    assert not link.send(RateCommand(0.1, 0.0))

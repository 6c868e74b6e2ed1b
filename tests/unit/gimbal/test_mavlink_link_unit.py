"""MavlinkGimbal without a peer: a stand-in FC link (its handler hook and send) drives the backend's
link states, its refusal of rates without control, the release on stop and a restart."""

from __future__ import annotations

import asyncio
import math
import time
from types import SimpleNamespace

from pbvs_companion.config.gimbal import MavlinkGimbalConfig
from pbvs_companion.fc.codec import MavCodec, mavlink2
from pbvs_companion.gimbal.mavlink_gimbal import ACKED_COMMANDS, MESSAGE_TYPES
from pbvs_companion.gimbal.mavlink_link import MavlinkGimbal
from pbvs_companion.messages import AngleCommand, RateCommand
from pbvs_companion.reconnect import LinkState
from pbvs_companion.sim.fc_peer import _quaternion

FC = MavCodec(1, 1)


def _from_fc(msg):
    (decoded,) = MavCodec(0, 0).feed(FC.encode(msg))
    return decoded


class FakeFc:
    """The FcLink surface the backend uses; records what is sent and answers like ArduPilot."""

    def __init__(self) -> None:
        self.state = LinkState.UP
        self.target_system, self.target_component = 1, 1
        self.config = SimpleNamespace(source_system=1, source_component=191)
        self.sent: list = []
        self.handlers: list = []
        self.registered: list = []

    def send(self, msg) -> bool:
        if self.state is not LinkState.UP:
            return False
        self.sent.append(msg)
        return True

    def add_handler(self, types, handler, *, acks_for=()):
        self.registered.append((frozenset(types), frozenset(acks_for)))
        self.handlers.append(handler)
        return lambda: self.handlers.remove(handler)

    def deliver(self, msg) -> None:
        for handler in list(self.handlers):
            handler(_from_fc(msg), time.monotonic_ns())

    def commands(self, command: int) -> list:
        return [m for m in self.sent if m.get_type() == "COMMAND_LONG" and m.command == command]


async def _until(cond, timeout_s: float = 2.0) -> bool:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not cond():
        if loop.time() > end:
            return False
        await asyncio.sleep(0.01)
    return True


def _attitude(boot_ms: int):
    return mavlink2.MAVLink_gimbal_device_attitude_status_message(
        0, 0, boot_ms, 44, list(_quaternion(0.0, -0.5, 0.1)), 0.0, 0.0, 0.0, 0, math.nan, math.nan, 1
    )


async def _bring_up(fc: FakeFc, gimbal: MavlinkGimbal) -> None:
    await gimbal.start()
    assert await _until(lambda: bool(fc.commands(mavlink2.MAV_CMD_REQUEST_MESSAGE)))
    fc.deliver(mavlink2.MAVLink_gimbal_manager_information_message(0, 0, 1, 0, 0, -1, 0.3, -3, 3))
    assert fc.commands(mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE)
    fc.deliver(mavlink2.MAVLink_command_ack_message(mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, 0, 0, 0, 1, 191))
    fc.deliver(_attitude(1000))
    assert await _until(lambda: gimbal.state is LinkState.UP)


async def test_the_backend_registers_for_its_messages_and_comes_up_on_control_and_attitude():
    fc = FakeFc()
    gimbal = MavlinkGimbal(MavlinkGimbalConfig(), fc)
    try:
        assert not gimbal.send(RateCommand(0.1, 0.1))  # not started: no control
        await _bring_up(fc, gimbal)
        assert fc.registered == [(MESSAGE_TYPES, ACKED_COMMANDS)]
        assert gimbal.send(RateCommand(0.1, -0.1))
        assert fc.sent[-1].get_type() == "GIMBAL_MANAGER_SET_PITCHYAW"
        assert not gimbal.send(AngleCommand(0.0, 0.0))
        health = gimbal.health()
        assert health.control_held
        assert health.primary_control == (1, 191)
        assert health.tx_dropped == 2
    finally:
        await gimbal.stop()


async def test_the_fc_link_down_takes_the_gimbal_down_and_back_rediscovers():
    fc = FakeFc()
    gimbal = MavlinkGimbal(MavlinkGimbalConfig(), fc)
    try:
        await _bring_up(fc, gimbal)
        fc.state = LinkState.WAITING
        assert await _until(lambda: gimbal.state is LinkState.DOWN)
        assert gimbal.health().last_error == "the FC link is waiting"
        assert not gimbal.send(RateCommand(0.1, 0.1))
        n = len(fc.commands(mavlink2.MAV_CMD_REQUEST_MESSAGE))
        fc.state = LinkState.UP
        assert await _until(lambda: len(fc.commands(mavlink2.MAV_CMD_REQUEST_MESSAGE)) > n)
        assert gimbal.state is LinkState.WAITING
    finally:
        await gimbal.stop()


async def test_stop_releases_control_and_a_restart_takes_it_again():
    fc = FakeFc()
    gimbal = MavlinkGimbal(MavlinkGimbalConfig(), fc)
    await _bring_up(fc, gimbal)

    async def ack_the_release() -> None:
        await _until(lambda: any(m.param1 == -3 for m in fc.commands(mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE)))
        fc.deliver(mavlink2.MAVLink_command_ack_message(mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, 0, 0, 0, 1, 191))

    acker = asyncio.create_task(ack_the_release())
    await gimbal.stop()
    await acker
    release = [m for m in fc.commands(mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE) if m.param1 == -3]
    assert len(release) == 1  # the ACK ended it
    zero = [m for m in fc.sent if m.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW"][-1]
    assert (zero.yaw_rate, zero.pitch_rate) == (0.0, 0.0)
    assert fc.sent.index(zero) < fc.sent.index(release[0])
    assert gimbal.state is LinkState.STOPPED
    assert fc.handlers == []
    fc.sent.clear()
    try:
        await _bring_up(fc, gimbal)  # a stopped backend may be started again
    finally:
        await gimbal.stop()

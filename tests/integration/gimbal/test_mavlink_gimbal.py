"""MavlinkGimbal through a real FcLink against the autopilot test peer as gimbal manager, over
127.0.0.1: discovery, control, the attitude stream, signs, release, refusal, silence, takeover."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator

import pytest
from async_support import wait_for

from pbvs_companion.config.fc import FcConfig
from pbvs_companion.config.gimbal import MavlinkGimbalConfig
from pbvs_companion.fc import FcLink
from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.gimbal.mavlink_link import MavlinkGimbal
from pbvs_companion.messages import GimbalAttitude, RateCommand
from pbvs_companion.reconnect import LinkState
from pbvs_companion.sim.fc_peer import AutopilotPeer
from pbvs_companion.sim.gimbal_manager_peer import GimbalManagerPeer

pytestmark = pytest.mark.integration

OWN = (1, 191)  # FcConfig's default source_system / source_component
CONFIG = MavlinkGimbalConfig(
    attitude_rate_hz=50.0, link_timeout_s=0.5, reconnect_backoff_min_s=0.2, reconnect_backoff_max_s=1.0
)


class Rig:
    def __init__(self, peer: AutopilotPeer, manager: GimbalManagerPeer, fc: FcLink, gimbal: MavlinkGimbal) -> None:
        self.peer, self.manager, self.fc, self.gimbal = peer, manager, fc, gimbal
        self.attitudes: list[tuple[int, GimbalAttitude]] = []

    async def up(self) -> None:
        await wait_for(lambda: self.gimbal.state is LinkState.UP, what="mavlink gimbal up")

    async def steer(self, yaw_rate: float, pitch_rate: float, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            assert self.gimbal.send(RateCommand(yaw_rate, pitch_rate))
            await asyncio.sleep(0.05)
        assert self.gimbal.send(RateCommand(0.0, 0.0))

    def ours(self) -> list:
        return [p for p in self.manager.pitchyaw if p.sender == OWN]


@contextlib.asynccontextmanager
async def rig(config: MavlinkGimbalConfig = CONFIG, **manager_kw) -> AsyncIterator[Rig]:
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot")
    manager = GimbalManagerPeer(peer, **manager_kw)
    await peer.start()
    fc = FcLink(FcConfig.model_validate({"endpoint": f"udpout:127.0.0.1:{peer.port}", "link_timeout_s": 2.0}))
    holder: list[Rig] = []
    gimbal = MavlinkGimbal(config, fc, on_message=lambda a: holder[0].attitudes.append((time.monotonic_ns(), a)))
    r = Rig(peer, manager, fc, gimbal)
    holder.append(r)
    await fc.start()
    await gimbal.start()
    try:
        yield r
    finally:
        await gimbal.stop()
        await fc.stop()
        await peer.stop()


async def test_discovers_takes_control_and_streams_attitude_at_the_asked_rate():
    async with rig() as r:
        await r.up()
        health = r.gimbal.health()
        assert health.control_held
        assert health.gimbal_device_id == 1
        assert health.manager == (1, 1)
        assert r.manager.primary == OWN
        assert r.peer.intervals_us[mavlink2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS] == pytest.approx(20_000.0)
        n0, t0 = len(r.attitudes), time.monotonic()
        await asyncio.sleep(2.0)
        rate_hz = (len(r.attitudes) - n0) / (time.monotonic() - t0)
        print(f"attitude rate {rate_hz:.1f} Hz (asked 50)")
        assert rate_hz > 0.6 * CONFIG.attitude_rate_hz  # loose: a loaded 2-core machine
        _, att = r.attitudes[-1]
        assert att.yaw_frame == "vehicle"
        assert att.tilt_frame == "horizon"
        yaw, pitch, _ = r.manager.angles_deg()
        assert math.degrees(att.pitch_rad) == pytest.approx(pitch, abs=0.5)
        assert math.degrees(att.yaw_rad) == pytest.approx(yaw, abs=0.5)
        # Stamped on the host clock from the FC's boot time: never after its arrival.
        assert all(a.t_ns <= arrival for arrival, a in r.attitudes)
        assert r.gimbal.health().attitude_rate_hz > 0.6 * CONFIG.attitude_rate_hz


@pytest.mark.parametrize(("yaw_rate", "pitch_rate"), [(0.4, 0.3), (-0.4, -0.3)])
async def test_rate_commands_move_the_gimbal_the_commanded_way(yaw_rate, pitch_rate):
    async with rig() as r:
        await r.up()
        yaw0, pitch0, _ = r.manager.angles_deg()
        reported0 = r.attitudes[-1][1]
        await r.steer(yaw_rate, pitch_rate, 0.6)
        await asyncio.sleep(0.2)
        yaw1, pitch1, _ = r.manager.angles_deg()
        assert math.copysign(1.0, yaw1 - yaw0) == math.copysign(1.0, yaw_rate)
        assert math.copysign(1.0, pitch1 - pitch0) == math.copysign(1.0, pitch_rate)
        assert abs(yaw1 - yaw0) > 10.0  # ~0.6 s at 23 deg/s
        reported1 = r.attitudes[-1][1]
        assert (reported1.yaw_rad - reported0.yaw_rad) * yaw_rate > 0
        assert (reported1.pitch_rad - reported0.pitch_rad) * pitch_rate > 0
        assert math.degrees(reported1.yaw_rad) == pytest.approx(yaw1, abs=1.0)
        sent = r.ours()
        assert sent
        assert all(math.isfinite(p.yaw_rate_rad_s) and math.isfinite(p.pitch_rate_rad_s) for p in sent)


async def test_rates_are_saturated_at_max_rate():
    async with rig(MavlinkGimbalConfig(max_rate_deg_s=20.0, reconnect_backoff_min_s=0.2)) as r:
        await r.up()
        assert r.gimbal.send(RateCommand(10.0, -math.inf))
        await wait_for(lambda: bool(r.ours()), what="a pitchyaw")
        last = r.ours()[-1]
        assert last.yaw_rate_rad_s == pytest.approx(math.radians(20.0), rel=1e-5)
        assert last.pitch_rate_rad_s == 0.0  # a non-finite rate is never sent
        assert r.gimbal.health().counters.rate_commands_saturated == 1


async def test_stop_releases_primary_control_after_a_zero_rate():
    async with rig() as r:
        await r.up()
        await r.steer(0.2, 0.0, 0.2)
        n_configures = len(r.manager.configures)
    # rig's exit stopped the gimbal (before the FC link)
    assert r.manager.primary == (0, 0)
    last_cfg = r.manager.configures[n_configures:]
    assert last_cfg
    assert (last_cfg[-1][1], last_cfg[-1][2]) == (-3, -3)
    last_rate = r.ours()[-1]
    assert (last_rate.yaw_rate_rad_s, last_rate.pitch_rate_rad_s) == (0.0, 0.0)
    assert r.gimbal.state is LinkState.STOPPED


async def test_a_manager_that_refuses_control_gets_a_clear_status_and_backed_off_retries(caplog):
    async with rig() as r:
        r.manager.refuse_control = mavlink2.MAV_RESULT_DENIED
        await wait_for(lambda: len(r.manager.configures) >= 4, timeout_s=8.0, what="4 configure attempts")
        health = r.gimbal.health()
        assert health.state is LinkState.WAITING
        assert not health.control_held
        assert "DO_GIMBAL_MANAGER_CONFIGURE: DENIED" in (health.last_error or "")
        gaps = [b[0] - a[0] for a, b in zip(r.manager.configures, r.manager.configures[1:], strict=False)]
        assert all(g >= 0.8 * 0.2e9 for g in gaps), gaps  # never faster than the backoff (jitter ≤ 20 %)
        assert gaps[-1] > gaps[0]  # and it grows
        assert not r.gimbal.send(RateCommand(0.1, 0.1))
        assert r.ours() == []
        # The backend reports its refusals (rate-limited); the FC link does not repeat each one.
        assert "FC refused command 1001" not in caplog.text
        r.manager.refuse_control = None
        await r.up()  # taken at the next attempt


async def test_silence_goes_stale_and_the_stream_resumes():
    async with rig() as r:
        await r.up()
        r.manager.silent = True
        await wait_for(lambda: r.gimbal.state is LinkState.STALE, what="stale")
        assert "no GIMBAL_DEVICE_ATTITUDE_STATUS" in (r.gimbal.health().last_error or "")
        assert r.gimbal.health().control_held
        r.manager.silent = False
        await r.up()


async def test_another_controller_taking_over_is_reported_and_not_fought_faster_than_the_backoff():
    async with rig() as r:
        await r.up()
        t_taken = time.monotonic_ns()
        r.manager.take_control(255, 190)
        await wait_for(lambda: r.gimbal.state is LinkState.WAITING, what="waiting after the takeover")
        health = r.gimbal.health()
        assert not health.control_held
        assert health.primary_control == (255, 190)
        assert "taken by system 255 component 190" in (health.last_error or "")
        assert health.counters.takeovers == 1
        assert not r.gimbal.send(RateCommand(0.1, 0.1))
        await r.up()  # asked again after the backoff, and granted
        retaken = [t for t, p1, _ in r.manager.configures if t > t_taken and p1 == -2]
        assert retaken
        assert retaken[0] - t_taken >= 0.8 * 0.2e9
        # Every rate command we sent went while the manager named us as the primary controller.
        assert all(p.primary == OWN for p in r.ours())


async def test_garbage_attitudes_are_refused_and_counted_and_the_stream_goes_on():
    async with rig() as r:
        await r.up()
        n0 = len(r.attitudes)
        nan = math.nan
        for q in ([nan, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [1.0, math.inf, 0.0, 0.0]):
            r.peer.send(
                mavlink2.MAVLink_gimbal_device_attitude_status_message(
                    0, 0, r.peer._boot_ms(r.peer._clock()), 44, q, nan, nan, nan, 0, nan, nan, 1
                )
            )
        await wait_for(lambda: sum(dict(r.gimbal.health().counters.attitudes_refused).values()) == 3, what="3 refused")
        assert dict(r.gimbal.health().counters.attitudes_refused) == {"q: non-finite": 2, "q: not a unit quaternion": 1}
        await wait_for(lambda: len(r.attitudes) > n0 + 10, what="the stream going on")
        assert all(math.isfinite(a.yaw_rad) and math.isfinite(a.pitch_rad) for _, a in r.attitudes)
        assert r.gimbal.state is LinkState.UP


async def test_the_fc_link_lost_and_back_rediscovers_and_takes_control_again():
    async with rig() as r:
        await r.up()
        r.peer.pause(True)
        await wait_for(lambda: r.gimbal.state is LinkState.DOWN, timeout_s=6.0, what="down with the FC link")
        assert not r.gimbal.health().control_held
        assert not r.gimbal.send(RateCommand(0.1, 0.0))
        n_info = len(r.peer.commands(mavlink2.MAV_CMD_REQUEST_MESSAGE))
        r.manager.primary = (0, 0)  # a rebooted FC has forgotten its controller
        r.peer.pause(False)
        await wait_for(lambda: r.gimbal.state is LinkState.UP, timeout_s=8.0, what="up again")
        assert len(r.peer.commands(mavlink2.MAV_CMD_REQUEST_MESSAGE)) > n_info  # discovered again
        assert r.manager.primary == OWN

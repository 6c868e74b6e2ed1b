"""FC liveness: after the heartbeat identified the autopilot, any valid frame from it keeps the link up."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

import pytest
from fc_link_helpers import fast_config, wait_for

from pbvs_companion.fc import FcLink, LinkState
from pbvs_companion.fc.codec import MavCodec, mavlink2

pytestmark = pytest.mark.integration

LINK_TIMEOUT_S = 2.0  # fast_config's fc.link_timeout_s


@dataclass(slots=True)
class RawPeer(asyncio.DatagramProtocol):
    """A bare UDP autopilot: sends only what the test tells it to, from ``sysid``."""

    transport: asyncio.DatagramTransport | None = None
    addr: tuple[str, int] | None = None
    received: list[str] = field(default_factory=list)
    codec: MavCodec = field(default_factory=lambda: MavCodec(1, 1))
    rx_codec: MavCodec = field(default_factory=lambda: MavCodec(255, 0))

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.addr = addr
        self.received.extend(m.get_type() for m in self.rx_codec.feed(data))

    def send(self, msg: object, sysid: int = 1, compid: int = 1) -> None:
        assert self.transport is not None
        assert self.addr is not None
        self.codec.set_source_system(sysid)
        self.codec.mav.srcComponent = compid
        self.transport.sendto(self.codec.encode(msg), self.addr)  # type: ignore[arg-type]

    def heartbeat(self, sysid: int = 1) -> None:
        self.send(
            mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3
            ),
            sysid,
        )

    def unknown(self, sysid: int = 1) -> None:
        """A MAVLink 2 frame of an id no dialect defines (its CRC cannot be checked), from ``sysid``."""
        assert self.transport is not None
        assert self.addr is not None
        payload = bytes(range(1, 9))
        msg_id = 0x7ABCDE
        header = bytes([0xFD, len(payload), 0, 0, 0, sysid, 1]) + msg_id.to_bytes(3, "little")
        self.transport.sendto(header + payload + b"\x12\x34", self.addr)

    def attitude(self, sysid: int = 1, compid: int = 1) -> None:
        self.send(mavlink2.MAVLink_attitude_message(0, 0.1, 0.0, 0.5, 0.0, 0.0, 0.0), sysid, compid)


@contextlib.asynccontextmanager
async def raw_link() -> AsyncIterator[tuple[FcLink, RawPeer]]:
    loop = asyncio.get_running_loop()
    transport, peer = await loop.create_datagram_endpoint(RawPeer, local_addr=("127.0.0.1", 0))
    port = transport.get_extra_info("sockname")[1]
    link = FcLink(fast_config(f"udpout:127.0.0.1:{port}"))
    try:
        await link.start()
        await wait_for(lambda: peer.addr is not None, what="the link's first heartbeat")
        yield link, peer
    finally:
        await link.stop()
        transport.close()


async def _stream(
    peer: RawPeer, seconds: float, sysid: int = 1, compid: int = 1, period_s: float = 0.1, *, unknown: bool = False
) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if unknown:
            peer.unknown(sysid)
        else:
            peer.attitude(sysid, compid)
        await asyncio.sleep(period_s)


async def test_stream_frames_keep_the_link_up_without_heartbeats():
    async with raw_link() as (link, peer):
        # Stream frames before any heartbeat do not bring the link up: nothing is identified.
        await _stream(peer, 0.5)
        assert link.state != LinkState.UP
        peer.heartbeat()
        await wait_for(lambda: link.state == LinkState.UP, what="link up on the heartbeat")
        assert link.autopilot.value == "ardupilot"
        # Twice the link timeout of ATTITUDE only: still up, heartbeat old, frames fresh.
        await _stream(peer, 2.0 * LINK_TIMEOUT_S)
        assert link.state == LinkState.UP
        health = link.health()
        assert health.heartbeat_age_s > LINK_TIMEOUT_S
        assert health.rx_age_s < 0.5
        # Then silence: down after the link timeout (loaded-machine margin on the upper side).
        silent_from = time.monotonic()
        await wait_for(lambda: link.state != LinkState.UP, timeout_s=LINK_TIMEOUT_S + 2.0, what="link down")
        assert time.monotonic() - silent_from >= LINK_TIMEOUT_S - 0.1
        # A valid frame from the identified autopilot brings it back (and re-requests streams).
        n_requests = peer.received.count("COMMAND_LONG")
        peer.attitude()
        await wait_for(lambda: link.state == LinkState.UP, what="link back on a stream frame")
        assert link.health().connects == 2
        await wait_for(lambda: peer.received.count("COMMAND_LONG") >= n_requests + 7, what="streams re-requested")


@pytest.mark.parametrize(
    ("sysid", "compid", "unknown"),
    [(7, 1, False), (1, 191, False), (1, 1, True)],
    ids=["other-system", "other-component", "unknown-id"],
)
async def test_no_proof_of_life_from_another_system_component_or_an_unknown_id(sysid, compid, unknown):
    async with raw_link() as (link, peer):
        peer.heartbeat()
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        ignored_before = link.health().rx_ignored
        silent_from = time.monotonic()
        await _stream(peer, LINK_TIMEOUT_S + 1.5, sysid=sysid, compid=compid, unknown=unknown)
        assert link.state != LinkState.UP
        assert time.monotonic() - silent_from >= LINK_TIMEOUT_S
        if compid == 1:
            assert link.health().rx_ignored > ignored_before


async def test_on_message_sees_the_autopilot_only_and_survives_a_failing_observer():
    async with raw_link() as (link, peer):
        seen: list[tuple[str, int, int]] = []

        def observer(msg, t_ns):
            seen.append((msg.get_type(), msg.get_srcSystem(), t_ns))

        def broken(msg, t_ns):
            raise RuntimeError("observer bug")

        remove = link.on_message(observer)
        link.on_message(broken)
        peer.attitude()  # before the lock: not the autopilot's yet
        peer.heartbeat()
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        peer.attitude(sysid=7)
        peer.attitude()
        await wait_for(lambda: [s for s in seen if s[0] == "ATTITUDE"], what="ATTITUDE observed")
        assert [s[0] for s in seen] == ["HEARTBEAT", "ATTITUDE"]
        assert all(s[1] == 1 for s in seen)
        assert all(isinstance(s[2], int) and s[2] > 0 for s in seen)
        assert link.attitude is not None  # the link still handled it
        assert link.health().handler_errors == 2  # the broken observer, counted twice
        remove()
        peer.attitude()
        await asyncio.sleep(0.2)
        assert len(seen) == 2
        assert link.health().handler_errors == 3


async def test_another_component_claiming_to_be_the_autopilot_does_not_take_the_link():
    async with raw_link() as (link, peer):
        peer.heartbeat()
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        impostor = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3
        )
        end = time.monotonic() + LINK_TIMEOUT_S + 0.5
        while time.monotonic() < end:
            peer.send(impostor, sysid=1, compid=5)
            peer.attitude()  # the autopilot's own stream, from component 1
            await asyncio.sleep(0.1)
        assert link.target_component == 1
        assert link.state == LinkState.UP
        assert link.health().rx_ignored > 0

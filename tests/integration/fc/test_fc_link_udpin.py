"""A ``udpin`` endpoint stays bound to its FC: another sender cannot take the link over.

The FC (the test peer) sends to the daemon's udpin port, as an FC configured to send to a
companion does; an attacker on another port sends garbage, unsigned frames and forged signed
frames. The FC must keep receiving the link's heartbeat (its only sign of the companion), the
attacker nothing; after the FC has been silent for ``link_timeout_s`` a new FC port is accepted.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
from collections.abc import AsyncIterator

import pytest
from fc_link_helpers import TRUTH, fast_config, wait_for

from pbvs_companion.fc import FcLink, LinkState
from pbvs_companion.fc.codec import MavCodec, mavlink2
from pbvs_companion.sim.fc_peer import AutopilotPeer, GnssPoint, GnssProfile

pytestmark = pytest.mark.integration

GOOD = GnssProfile((GnssPoint(0.0, hdop=0.8, h_acc_m=0.6),))


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Attacker(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.received = 0
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:  # type: ignore[no-untyped-def]
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:  # type: ignore[no-untyped-def]
        self.received += 1


def _heartbeat(codec: MavCodec) -> bytes:
    msg = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mavlink2.MAV_STATE_STANDBY, 3
    )
    return codec.encode(msg)


def _forged_signed(msg) -> bytes:
    """A signed frame from system 1 with a timestamp far ahead and a signature made without the key."""
    codec = MavCodec(1, 1)
    codec.enable_signing(os.urandom(32), 0, 2**47)
    return codec.encode(msg)


@contextlib.asynccontextmanager
async def udpin_link(key: bytes | None = None) -> AsyncIterator[tuple[FcLink, AutopilotPeer, _Attacker]]:
    port = _free_udp_port()
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD, signing_key=key)
    peer.set_truth(*TRUTH)
    link = FcLink(fast_config(f"udpin:127.0.0.1:{port}"), signing_key=key)
    loop = asyncio.get_running_loop()
    transport, attacker = await loop.create_datagram_endpoint(_Attacker, remote_addr=("127.0.0.1", port))
    try:
        await link.start()
        await peer.start()
        peer.connect_to("127.0.0.1", port)
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        yield link, peer, attacker
    finally:
        transport.close()
        await link.stop()
        await peer.stop()


async def _attack(attacker: _Attacker, *datagrams: bytes) -> None:
    """Send ``datagrams`` over and over, 200 a second (more often than the FC speaks), until cancelled."""
    assert attacker.transport is not None
    while True:
        for data in datagrams:
            attacker.transport.sendto(data)
        await asyncio.sleep(0.005)


async def _fc_still_hears_the_link(link: FcLink, peer: AutopilotPeer, attacker: _Attacker, *datagrams: bytes) -> None:
    """Attack for 2.5 s (past link_timeout_s: a cut-off FC would have lost the link by then)."""
    task = asyncio.create_task(_attack(attacker, *datagrams))
    n = len(peer.messages("HEARTBEAT"))
    try:
        await asyncio.sleep(2.5)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    assert len(peer.messages("HEARTBEAT")) >= n + 2, "the FC no longer receives the link's heartbeat"
    assert link.state == LinkState.UP


async def test_garbage_and_unsigned_frames_from_another_port_change_nothing():
    async with udpin_link() as (link, peer, attacker):
        rogue = MavCodec(1, 1)
        await _fc_still_hears_the_link(
            link,
            peer,
            attacker,
            os.urandom(40),
            _heartbeat(rogue),  # a valid heartbeat of the FC's system, from the wrong address
            rogue.encode(mavlink2.MAVLink_gps_raw_int_message(0, 0, 0, 0, 0, 9999, 0, 0, 0, 0)),
        )
        assert attacker.received == 0
        assert link.gnss is not None
        assert link.gnss.fix_type == 3
        assert link.health().rx_foreign_datagrams >= 15


async def test_signed_link_cannot_be_cut_off_by_a_sender_without_the_key():
    key = os.urandom(32)
    async with udpin_link(key) as (link, peer, attacker):
        forged = _forged_signed(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3))
        await _fc_still_hears_the_link(link, peer, attacker, os.urandom(40), _heartbeat(MavCodec(1, 1)), forged)
        assert attacker.received == 0
        # On the FC's own path (a radio an attacker can transmit on): a forged signed frame with a
        # far-future timestamp must not make the FC's genuine frames "old".
        peer.send_raw(_forged_signed(mavlink2.MAVLink_attitude_message(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
        await _fc_still_hears_the_link(link, peer, attacker)
        assert link.health().rx_signature_rejected >= 1


async def test_the_link_follows_the_fc_to_a_new_port_after_it_went_silent():
    async with udpin_link() as (link, peer, attacker):
        del attacker
        port = link.endpoint.port
        await peer.stop()
        await wait_for(lambda: link.state != LinkState.UP, timeout_s=4.0, what="link loss")
        rebooted = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)  # the FC rebooted: a new source port
        await rebooted.start()
        try:
            rebooted.connect_to("127.0.0.1", port)
            await wait_for(lambda: link.state == LinkState.UP, timeout_s=4.0, what="relink on the new port")
            await wait_for(lambda: len(rebooted.messages("HEARTBEAT")) >= 1, what="heartbeat to the new port")
        finally:
            await rebooted.stop()

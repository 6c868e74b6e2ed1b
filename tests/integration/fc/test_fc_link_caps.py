"""An FC that floods STATUSTEXT or TIMESYNC requests cannot flood the journal or make the link a
flood amplifier (docs/faults.md): the autopilot test peer sends 200 of each at once."""

from __future__ import annotations

import asyncio
import logging
import time

import pytest
from fc_link_helpers import link_and_peer, wait_for

from pbvs_companion.fc import LinkState
from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.fc.link import STATUSTEXT_PER_S, TIMESYNC_REPLIES_PER_S
from pbvs_companion.sim.fc_peer import AutopilotPeer, GnssProfile

pytestmark = pytest.mark.integration

FLOOD = 200
SETTLE_S = 0.3


async def _flood(peer: AutopilotPeer, make) -> float:
    """Send ``FLOOD`` messages at once, let them arrive; the seconds the link had to answer them."""
    start = time.monotonic()
    for i in range(FLOOD):
        peer.send(make(i))
    await asyncio.sleep(SETTLE_S)
    return time.monotonic() - start


async def test_statustext_flood_reaches_the_journal_capped_and_printable(caplog: pytest.LogCaptureFixture) -> None:
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GnssProfile())
    caplog.set_level(logging.INFO, logger="pbvs_companion.fc")
    async with link_and_peer(peer) as link:
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        caplog.clear()
        # An escape sequence and a newline: a forged journal line if written raw.
        text = b"\x1b[2J\nCRITICAL fake \x07"
        elapsed_s = await _flood(peer, lambda i: mavlink2.MAVLink_statustext_message(4, text + str(i).encode(), 0, 0))
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("FC: ")]
    # A bucket of STATUSTEXT_PER_S, refilled at that rate while the flood was read.
    assert STATUSTEXT_PER_S <= len(lines) <= STATUSTEXT_PER_S * (1 + elapsed_s) + 1, (len(lines), elapsed_s)
    assert all(line.isprintable() for line in lines), lines
    assert lines[0] == "FC: ?[2J?CRITICAL fake ?0"
    summaries = [r.getMessage() for r in caplog.records if "STATUSTEXT: rate" in r.getMessage()]
    assert summaries, "the dropped STATUSTEXT are not summarised"


async def test_timesync_request_flood_is_answered_at_the_capped_rate() -> None:
    peer = AutopilotPeer("udp:127.0.0.1:0", "px4", GnssProfile())
    async with link_and_peer(peer) as link:
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        await asyncio.sleep(0.1)
        peer.clear()
        elapsed_s = await _flood(peer, lambda i: mavlink2.MAVLink_timesync_message(0, 1_000_000 + i))
        replies = [r.msg for r in peer.messages("TIMESYNC") if r.msg.tc1 != 0]
    assert TIMESYNC_REPLIES_PER_S <= len(replies) <= TIMESYNC_REPLIES_PER_S * (1 + elapsed_s) + 1, (
        len(replies),
        elapsed_s,
    )
    # Each answer echoes its request: the first ones, in order.
    assert [r.ts1 for r in replies[: int(TIMESYNC_REPLIES_PER_S)]] == [
        1_000_000 + i for i in range(int(TIMESYNC_REPLIES_PER_S))
    ]

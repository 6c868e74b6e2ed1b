"""``estimation.filter.max_fix_age_s``: no PBVS fix older than it goes to the FC, and the health says why."""

from __future__ import annotations

import asyncio
import time

from fc_link_helpers import TRUTH, estimate, fast_config, wait_for

from pbvs_companion.fc import FcLink, LinkState
from pbvs_companion.sim.fc_peer import AutopilotPeer, GnssPoint, GnssProfile

GOOD = GnssProfile((GnssPoint(0.0, hdop=0.8, h_acc_m=0.6),))


async def test_fixes_older_than_max_fix_age_s_are_never_sent():
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)
    await peer.start()
    peer.set_truth(*TRUTH)
    # 150 ms old: within fc.output.max_fix_age_ms (250 ms), beyond max_fix_age_s (0.1 s). No GNSS
    # passthrough: every GPS_INPUT is then a PBVS fix.
    config = fast_config(f"udpout:127.0.0.1:{peer.port}", mode="gps_input", gnss_passthrough=False)
    link = FcLink(config, max_fix_age_s=0.1)
    try:
        await link.start()
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        for _ in range(10):
            link.submit(estimate(time.monotonic_ns() - 150_000_000))
            await asyncio.sleep(0.05)
        assert peer.messages("GPS_INPUT") == []
        health = link.health()
        assert health.tx_suppressed_stale > 0
        assert health.output_held == "newest PBVS fix older than 0.1 s"
        # A fix within the limit goes out, and the health no longer holds.
        link.submit(estimate(time.monotonic_ns() - 50_000_000))
        await wait_for(lambda: len(peer.messages("GPS_INPUT")) == 1, what="one GPS_INPUT")
        assert link.health().output_held == ""
    finally:
        await link.stop()
        await peer.stop()

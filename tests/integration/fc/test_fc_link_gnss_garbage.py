"""A GNSS fix that cannot be (latitude past the pole, altitude 2 000 km) is no good GNSS: it must
not release PBVS (the FC link against the autopilot test peer)."""

from __future__ import annotations

import asyncio

import pytest
from fc_link_helpers import TRUTH, link_and_peer, wait_for

from pbvs_companion.fc import LinkState
from pbvs_companion.sim.fc_peer import AutopilotPeer, GnssPoint, GnssProfile

pytestmark = pytest.mark.integration

BAD = GnssProfile((GnssPoint(0.0, hdop=15.0, h_acc_m=12.0, satellites=5),))
GOOD = GnssProfile((GnssPoint(0.0, hdop=0.8, h_acc_m=0.6, satellites=14),))


@pytest.mark.parametrize(("lat_deg", "alt_m"), [(90.00001, TRUTH[2]), (TRUTH[0], 2_000_000.0)])
async def test_an_impossible_fix_with_good_hdop_does_not_release_pbvs(lat_deg, alt_m):
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", BAD)
    async with link_and_peer(peer) as link:
        await wait_for(lambda: link.engaged, timeout_s=5.0, what="engaged on HDOP 15")
        # The FC now reports a perfect-looking fix at a place no aircraft can be.
        peer.set_truth(lat_deg, TRUTH[1], alt_m)
        peer.set_profile(GOOD)
        # fast_config: release_dwell_s 0.6, min_dwell_s 0.5; GPS_RAW_INT at 20 Hz.
        await asyncio.sleep(2.5)
        assert link.engaged, "an impossible fix counted as good GNSS and released PBVS"
        assert link.state == LinkState.UP
        refused = dict(link.health().rx_refused)
        assert sum(n for reason, n in refused.items() if reason.startswith("GPS_RAW_INT.")) >= 20, refused
        assert link.gnss is None or link.gnss.hdop > 10.0  # the last report used is still the bad one
        # And the real position back: GNSS good again releases as before.
        peer.set_truth(*TRUTH)
        await wait_for(lambda: not link.engaged, timeout_s=5.0, what="release on good GNSS")

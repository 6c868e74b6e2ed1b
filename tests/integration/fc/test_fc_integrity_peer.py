"""A spoofed GNSS (good DOP, drifting fix) against the FC link and the autopilot test peer: the integrity test
engages PBVS through the handover switch with a STATUSTEXT saying by how much, and releases once GNSS agrees."""

from __future__ import annotations

import asyncio
import itertools
import time

import pytest
from fc_link_helpers import TRUTH, estimate, feeding, link_and_peer, wait_for

from pbvs_companion.fc import LinkState
from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.fc.encoders import offset_position
from pbvs_companion.fc.gnss_state import HandoverState
from pbvs_companion.fc.link import TRANSITION_TEXT_GAP_NS
from pbvs_companion.sim.fc_peer import AutopilotPeer, GnssPoint, GnssProfile

pytestmark = pytest.mark.integration

GOOD = GnssProfile((GnssPoint(0.0, hdop=0.8, h_acc_m=0.6, satellites=14),))
DRIFT_M_S = 1.0
ARM_S = 1.5  # PBVS agreeing this long before the test acts (shipped: 5 s)


async def _drift(peer: AutopilotPeer, rate_m_s: float, stop: asyncio.Event) -> None:
    """The GPS_RAW_INT position walks east at ``rate_m_s`` from now until ``stop``; then it is the truth again."""
    t0 = time.monotonic()
    while not stop.is_set():
        lat, lon = offset_position(TRUTH[0], TRUTH[1], 0.0, rate_m_s * (time.monotonic() - t0))
        peer.set_truth(lat, lon, TRUTH[2], (0.0, rate_m_s, 0.0))
        await asyncio.sleep(0.02)
    peer.set_truth(*TRUTH)


async def test_drifting_gnss_with_good_dop_engages_then_releases_after_agreement():
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)
    async with link_and_peer(peer, mode="gps_input") as link, feeding(link, estimate):
        link.integrity.cfg = link.config.gnss.model_copy(
            update={"integrity": link.config.gnss.integrity.model_copy(update={"arm_s": ARM_S})}
        )  # short, so that the test takes seconds (the logic is the same)
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        await wait_for(lambda: link.integrity.armed, timeout_s=ARM_S + 3.0, what="PBVS proven")
        assert not link.engaged
        assert link.gnss_trusted_for_learning
        assert link.fc_velocity_trusted
        stop = asyncio.Event()
        drift = asyncio.create_task(_drift(peer, DRIFT_M_S, stop))
        t_start = time.monotonic()
        try:
            await wait_for(lambda: link.engaged, timeout_s=10.0, what="integrity engage")
            engaged_after_s = time.monotonic() - t_start
            assert not link.gnss_trusted_for_learning
            # The FC's EKF velocity follows the spoofed GNSS until the FC is switched onto PBVS.
            assert link.fc_velocity_trusted == (link.output.handover.state is HandoverState.ENGAGED)
            engage = link.transitions[-1]
            assert engage.reason.startswith("GNSS off by ")
            # A drift's Doppler velocity is off from its first second: the velocity test raises the
            # alarm before the position's 2.3 m threshold is reached, and the text says how fast.
            offset_m = int(engage.reason.split()[3].rstrip(","))
            assert offset_m <= 2, engage.reason
            speed_m_s = float(engage.reason.split()[-2])
            assert 0.5 <= speed_m_s <= 1.5 * DRIFT_M_S, engage.reason
            assert engaged_after_s < 5.0
            texts = [r.msg for r in peer.messages("STATUSTEXT") if r.msg.text.startswith("PBVS engaged: GNSS off by")]
            assert texts
            assert texts[0].severity == mavlink2.MAV_SEVERITY_WARNING
            # The same switch as on bad DOP: GPS_PRIMARY onto the PBVS instance (GPS2).
            await wait_for(
                lambda: any(
                    r.msg.param_id == "GPS_PRIMARY" and r.msg.param_value == 1.0 for r in peer.messages("PARAM_SET")
                ),
                what="GPS_PRIMARY=1",
            )
            await asyncio.sleep(0.5)  # still drifting: still engaged (the alarm holds, DOP good or not)
            assert link.engaged
            assert link.fc_velocity_trusted  # the FC navigates on PBVS now
        finally:
            stop.set()
            await drift
        await wait_for(lambda: not link.engaged, timeout_s=10.0, what="release after agreement")
        release = link.transitions[-1]
        assert release.t_ns - engage.t_ns >= link.config.gnss.release_dwell_s * 1e9
        assert [t.engaged for t in link.transitions] == [True, False]
        assert link.gnss_trusted_for_learning
        assert link.fc_velocity_trusted


async def test_jamming_on_and_off_sends_engage_release_texts_no_closer_than_two_seconds():
    # Losses of fix 0.4 s apart from a release: the engage must not wait, its STATUSTEXT must.
    jam = GnssProfile(
        (
            GnssPoint(0.0, hdop=0.8, h_acc_m=0.6),
            GnssPoint(0.3, fix_type=1),
            GnssPoint(0.8, hdop=0.8, h_acc_m=0.6),
            GnssPoint(2.0, fix_type=1),
            GnssPoint(2.6, hdop=0.8, h_acc_m=0.6),
        )
    )
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)
    async with link_and_peer(peer, mode="gps_input") as link:
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        peer.set_profile(jam)
        await wait_for(lambda: len(link.transitions) >= 4, timeout_s=10.0, what="engage, release, engage, release")
        await asyncio.sleep(TRANSITION_TEXT_GAP_NS / 1e9 + 0.3)
        texts = [r for r in peer.messages("STATUSTEXT") if r.msg.text.startswith(("PBVS engaged", "PBVS released"))]
        events = [r for r in peer.messages("STATUSTEXT") if r.msg.text.startswith(("PBVS handover", "PBVS health"))]
        gaps = [(b.t_ns - a.t_ns) / 1e9 for a, b in itertools.pairwise(sorted(texts + events, key=lambda r: r.t_ns))]
        assert all(g >= 1.9 for g in gaps), gaps  # the target: at most one per 2 s
        # The GCS's last word is the state the monitor is in (released after the last loss).
        assert not link.engaged
        assert texts[-1].msg.text.startswith("PBVS released")
        assert texts[0].msg.text.startswith("PBVS engaged")

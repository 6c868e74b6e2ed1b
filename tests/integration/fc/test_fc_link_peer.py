from __future__ import annotations

import asyncio
import itertools
import json
import os
import sys
import time

import pytest
from fc_link_helpers import TRUTH, estimate, fast_config, feeding, link_and_peer, wait_for

from pbvs_companion.fc import FcLink, LinkState
from pbvs_companion.fc.codec import MavCodec, mavlink2
from pbvs_companion.fc.encoders import GeoOrigin, ned_from_origin
from pbvs_companion.fc.gpstime import unix_ns_to_gps_week_ms
from pbvs_companion.sim.fc_peer import AutopilotPeer, GnssPoint, GnssProfile

pytestmark = pytest.mark.integration

GOOD = GnssProfile((GnssPoint(0.0, hdop=0.8, h_acc_m=0.6),))


def _dist_to_truth_m(lat_e7: int, lon_e7: int) -> tuple[float, float]:
    n, e, _ = ned_from_origin(lat_e7 * 1e-7, lon_e7 * 1e-7, 0.0, GeoOrigin(TRUTH[0], TRUTH[1], 0.0))
    return n, e


@pytest.mark.parametrize(("autopilot", "expected"), [("ardupilot", "ardupilot"), ("px4", "px4")])
async def test_heartbeat_fields_and_stream_requests(autopilot, expected):
    peer = AutopilotPeer("udp:127.0.0.1:0", autopilot, GOOD)
    async with link_and_peer(peer) as link:
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        await wait_for(lambda: len(peer.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)) >= 7, what="stream requests")
        assert link.autopilot.value == expected
        hb = peer.messages("HEARTBEAT")[0].msg
        assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
        assert hb.get_srcComponent() == 191
        assert hb.get_header().mlen > 0
        assert hb.get_msgbuf()[0] == 0xFD
        requested = {int(r.msg.param1): r.msg.param2 for r in peer.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)}
        streams = link.config.streams
        assert requested[mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT] == pytest.approx(1e6 / streams.gps_raw_int_hz)
        assert requested[mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME] == pytest.approx(1e6 / streams.system_time_hz)
        assert requested[mavlink2.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(1e6 / streams.attitude_hz)
        for mid in (
            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
            mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
        ):
            assert mid in requested
        cmd = peer.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)[0].msg
        assert (cmd.target_system, cmd.target_component) == (1, 1)
        # heartbeat is ~1 Hz: count over a window
        n0 = len(peer.messages("HEARTBEAT"))
        await asyncio.sleep(2.1)
        assert 1 <= len(peer.messages("HEARTBEAT")) - n0 <= 4
        assert link.attitude is not None
        assert link.gnss is not None
        assert link.gnss.hdop == pytest.approx(0.8)
        assert link.gnss.h_acc_m == pytest.approx(0.6)


async def test_engage_release_hysteresis_without_flapping():
    # ±2.5 uniform HDOP noise on every phase: around the engage threshold (9 -> 6.5..11.5), clearly bad,
    # around the release threshold (6 -> 3.5..8.5), then good (1 -> 0.01..3.5).
    rng_profile = GnssProfile(
        (
            GnssPoint(0.0, hdop=0.8),
            GnssPoint(0.5, hdop=9.0),
            GnssPoint(1.5, hdop=13.0),
            GnssPoint(2.5, hdop=6.0),
            GnssPoint(4.0, hdop=1.0, h_acc_m=0.5),
        ),
        hdop_noise=2.5,
        seed=7,
    )
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)
    async with link_and_peer(peer) as link:
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        peer.set_profile(rng_profile)
        await wait_for(lambda: len(link.transitions) >= 2, timeout_s=10.0, what="engage + release")
        await asyncio.sleep(0.5)
        assert [t.engaged for t in link.transitions] == [True, False]
        texts = [r.msg.text for r in peer.messages("STATUSTEXT")]
        assert any(t.startswith("PBVS engaged: HDOP") for t in texts)
        assert any(t.startswith("PBVS released: HDOP") for t in texts)
        engage_text = next(r.msg for r in peer.messages("STATUSTEXT") if r.msg.text.startswith("PBVS engaged"))
        assert engage_text.severity == mavlink2.MAV_SEVERITY_WARNING
        # the release came only after the profile's good phase had lasted release_dwell_s
        release = link.transitions[1]
        assert release.hdop < 5.0
        assert release.t_ns - link.transitions[0].t_ns >= link.config.gnss.min_dwell_s * 1e9


@pytest.mark.parametrize("pbvs_has_fix", [False, True])
async def test_engage_text_says_when_pbvs_has_no_fix_to_give(pbvs_has_fix):
    # At boot GNSS is often without a fix: the monitor engages at once, and "PBVS engaged" alone
    # would read as PBVS navigating while the FC is still on its own (bad) GNSS.
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GnssProfile((GnssPoint(0.0, fix_type=0),)))
    async with link_and_peer(peer, mode="gps_input") as link:
        await wait_for(lambda: link.fc_clock.valid, what="SYSTEM_TIME")
        if pbvs_has_fix:
            async with feeding(link, lambda t: estimate(t - 30_000_000)):
                await wait_for(lambda: link.transitions, timeout_s=10.0, what="engage")
        else:
            await wait_for(lambda: link.transitions, timeout_s=10.0, what="engage")
        await wait_for(
            lambda: any(r.msg.text.startswith("PBVS engaged") for r in peer.messages("STATUSTEXT")), what="text"
        )
        text = next(r.msg.text for r in peer.messages("STATUSTEXT") if r.msg.text.startswith("PBVS engaged"))
        assert text.startswith("PBVS engaged: fix type 0")
        assert text.endswith("; no PBVS fix yet") is not pbvs_has_fix
        assert len(text) <= 50


async def test_gps_input_fields_units_and_gps_time():
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)
    async with link_and_peer(peer, mode="gps_input") as link:
        await wait_for(lambda: link.fc_clock.valid, what="SYSTEM_TIME")
        async with feeding(link, lambda t: estimate(t - 30_000_000, d_north_m=1.0)):
            await wait_for(lambda: len(peer.messages("GPS_INPUT")) >= 5, what="GPS_INPUT")
        rec = peer.messages("GPS_INPUT")[-1]
        m = rec.msg
        n, e = _dist_to_truth_m(m.lat, m.lon)
        assert (n, e) == pytest.approx((1.0, 0.0), abs=0.02)  # degE7 decoded back to metres
        assert m.alt == pytest.approx(TRUTH[2] + 2.0)
        assert m.fix_type == 3
        assert m.gps_id == 1
        assert m.yaw == 0
        assert m.horiz_accuracy == pytest.approx(0.7)
        assert m.hdop == pytest.approx(0.7)
        # validity time = arrival time - ~30 ms (estimate age) - transport; GPS week/ms from wall clock
        week_now, ms_now = unix_ns_to_gps_week_ms(time.time_ns() - (time.monotonic_ns() - rec.t_ns))
        assert m.time_week == week_now
        assert 0 <= ms_now - m.time_week_ms < 300
        assert abs(m.time_usec / 1e6 - time.time()) < 5.0


async def test_vision_position_sets_origin_and_sends_speed():
    peer = AutopilotPeer("udp:127.0.0.1:0", "px4", GOOD, origin=None)
    async with link_and_peer(peer, mode="vision_position", rate_hz=30.0) as link:
        await wait_for(lambda: link.gnss is not None, what="GPS_RAW_INT")
        async with feeding(
            link, lambda t: estimate(t, d_north_m=3.0, d_east_m=-2.0, vel_ned_m_s=(0.5, 0.1, 0.0)), 0.02
        ):
            await wait_for(lambda: len(peer.messages("VISION_POSITION_ESTIMATE")) >= 10, what="VPE")
        sets = peer.messages("SET_GPS_GLOBAL_ORIGIN")
        assert len(sets) == 1
        assert (sets[0].msg.latitude, sets[0].msg.longitude) == (round(TRUTH[0] * 1e7), round(TRUTH[1] * 1e7))
        assert sets[0].msg.altitude == round(TRUTH[2] * 1000)  # mm MSL
        vpe = peer.messages("VISION_POSITION_ESTIMATE")[-1].msg
        assert (vpe.x, vpe.y, vpe.z) == pytest.approx((3.0, -2.0, -2.0), abs=0.02)
        assert vpe.reset_counter == 1
        assert vpe.covariance[0] == pytest.approx(0.49)
        assert vpe.covariance[6] == pytest.approx(0.36)
        vse = peer.messages("VISION_SPEED_ESTIMATE")[-1].msg
        assert (vse.x, vse.y, vse.z) == pytest.approx((0.5, 0.1, 0.0))
        assert link.switch_method() == "none"  # PX4: EV fusion, no source switching


async def test_global_position_sensor_fields():
    peer = AutopilotPeer("udp:127.0.0.1:0", "px4", GOOD)
    async with link_and_peer(peer, mode="global_position_sensor") as link:
        async with feeding(link, lambda t: estimate(t - 20_000_000, d_east_m=4.0)):
            await wait_for(lambda: len(peer.messages("GLOBAL_POSITION_SENSOR")) >= 3, what="GPS sensor msg")
        m = peer.messages("GLOBAL_POSITION_SENSOR")[-1].msg
        assert m.source == mavlink2.GLOBAL_POSITION_SRC_VISION
        n, e = _dist_to_truth_m(m.lat, m.lon)
        assert (n, e) == pytest.approx((0.0, 4.0), abs=0.02)
        assert m.eph == pytest.approx(0.7)
        assert m.epv == pytest.approx(0.8)
        assert 20_000 <= m.processing_time < 300_000  # us: exposure-to-transmission
        assert m.target_system == link.target_system


async def test_stale_fixes_are_never_sent():
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)
    # No GNSS passthrough here: every GPS_INPUT is then a PBVS fix (the passthrough has its own tests).
    async with link_and_peer(peer, mode="gps_input", max_fix_age_ms=100.0, gnss_passthrough=False) as link:
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        async with feeding(link, lambda t: estimate(t - 150_000_000)):  # always 150 ms old
            await asyncio.sleep(0.6)
        assert peer.messages("GPS_INPUT") == []
        assert link.health().tx_suppressed_stale > 0
        # one fresh fix is sent once, then never repeated as it ages
        link.submit(estimate(time.monotonic_ns()))
        await wait_for(lambda: len(peer.messages("GPS_INPUT")) == 1, what="one GPS_INPUT")
        await asyncio.sleep(0.4)
        assert len(peer.messages("GPS_INPUT")) == 1


@pytest.mark.parametrize("kind", ["udp", "tcp"])
async def test_reconnect_after_peer_restart(kind):
    peer = AutopilotPeer(f"{kind}:127.0.0.1:0", "ardupilot", GOOD)
    endpoint_kind = "udpout" if kind == "udp" else "tcp"
    async with link_and_peer(peer, endpoint_kind) as link:
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        port = peer.port
        await peer.stop()
        await wait_for(lambda: link.state != LinkState.UP, timeout_s=4.0, what="link loss detected")
        peer2 = AutopilotPeer(f"{kind}:127.0.0.1:{port}", "px4", GOOD)
        await peer2.start()
        try:
            await wait_for(
                lambda: link.state == LinkState.UP and link.autopilot.value == "px4",
                timeout_s=6.0,
                what="reconnect",
            )
            await wait_for(
                lambda: len(peer2.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)) >= 7, what="streams re-requested"
            )
            assert link.health().connects == 2
        finally:
            await peer2.stop()


async def test_signing_accepted_and_unsigned_rejected(tmp_path):
    key = os.urandom(32)
    key_file = tmp_path / "mavlink.key"
    key_file.write_bytes(key)
    key_file.chmod(0o600)
    signed_peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD, signing_key=key)
    await signed_peer.start()
    cfg = fast_config(f"udpout:127.0.0.1:{signed_peer.port}").model_copy(update={"signing_key_file": key_file})
    link = FcLink(cfg)
    try:
        await link.start()
        await wait_for(lambda: link.state == LinkState.UP, what="signed link up")
        assert signed_peer.codec.counters.rx_signature_rejected == 0
        assert all(r.msg.get_msgbuf()[2] & mavlink2.MAVLINK_IFLAG_SIGNED for r in signed_peer.received)
        # an unsigned sender on the same link is rejected and counted
        rogue = MavCodec(1, 1)
        signed_peer.send_raw(rogue.encode(mavlink2.MAVLink_gps_raw_int_message(0, 0, 0, 0, 0, 9999, 0, 0, 0, 0)))
        await wait_for(lambda: link.health().rx_signature_rejected >= 1, what="unsigned rejected")
        assert link.gnss is None or link.gnss.fix_type != 0 or link.gnss.hdop != 99.99
    finally:
        await link.stop()
        await signed_peer.stop()
    unsigned_peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)
    await unsigned_peer.start()
    link = FcLink(fast_config(f"udpout:127.0.0.1:{unsigned_peer.port}"), signing_key=key)
    try:
        await link.start()
        await wait_for(lambda: link.health().rx_signature_rejected >= 3, what="unsigned peer rejected")
        assert link.state != LinkState.UP
        assert link.gnss is None
    finally:
        await link.stop()
        await unsigned_peer.stop()


async def test_malformed_bytes_counted_link_survives():
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)
    async with link_and_peer(peer) as link:
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        good = MavCodec(1, 1).encode(mavlink2.MAVLink_system_time_message(0, 1))
        bad_crc = bytearray(good)
        bad_crc[-2] ^= 0x55
        peer.send_raw(b"\x00\xff\x13garbage-not-mavlink")
        peer.send_raw(bytes(bad_crc))
        peer.send_raw(os.urandom(500))
        await wait_for(lambda: link.health().rx_bad_events >= 2, what="bad frames counted")
        n = link.health().rx_messages
        await wait_for(lambda: link.health().rx_messages > n + 5, what="link still decoding")
        assert link.state == LinkState.UP
        assert link.health().handler_errors == 0


async def test_other_systems_are_ignored():
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)
    async with link_and_peer(peer) as link:
        await wait_for(lambda: link.gnss is not None, what="GNSS from FC")
        other = MavCodec(42, 1)
        for _ in range(5):
            peer.send_raw(other.encode(mavlink2.MAVLink_gps_raw_int_message(0, 1, 0, 0, 0, 5000, 0, 0, 0, 3)))
        peer.send_raw(other.encode(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)))
        ignored = link.health().rx_ignored
        await wait_for(lambda: link.health().rx_ignored >= ignored + 1, what="ignored counted")
        await asyncio.sleep(0.2)
        assert link.target_system == 1
        assert link.autopilot.value == "ardupilot"
        assert not link.engaged
        assert link.gnss.fix_type == 3


async def test_gps_input_handover_without_jump():
    """Engage with PBVS 5 m off the EKF: the FC sees its own position first, then a smooth drift."""
    profile = GnssProfile(
        (GnssPoint(0.0, hdop=0.8), GnssPoint(0.6, hdop=15.0, h_acc_m=8.0), GnssPoint(3.5, hdop=0.9, h_acc_m=0.5))
    )
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)
    async with link_and_peer(peer, mode="gps_input") as link:
        await wait_for(lambda: link.state == LinkState.UP and link._ekf_pos is not None, what="EKF position")
        assert link.switch_method() == "gps_primary"
        async with feeding(link, lambda t: estimate(t, d_north_m=5.0), 0.02):
            peer.set_profile(profile)
            await wait_for(lambda: peer.params.get("GPS_PRIMARY") == 1.0, timeout_s=5.0, what="GPS_PRIMARY=1")
            t_switch = next(r.t_ns for r in peer.received if r.type == "PARAM_SET")
            await wait_for(lambda: len(link.transitions) >= 2, timeout_s=8.0, what="release")
            await wait_for(lambda: peer.params.get("GPS_PRIMARY") == 0.0, timeout_s=4.0, what="GPS_PRIMARY=0")
            t_back = [r.t_ns for r in peer.received if r.type == "PARAM_SET"][-1]
        gps = [(r.t_ns, *_dist_to_truth_m(r.msg.lat, r.msg.lon)) for r in peer.messages("GPS_INPUT")]
        before = [n for t, n, _ in gps if t < t_switch]
        assert before[-1] == pytest.approx(5.0, abs=0.05)  # shadow: raw PBVS into GPS2
        engaged = [(t, n) for t, n, _ in gps if t_switch <= t < t_back]
        # the first fix the FC takes from GPS2 is where the EKF already is (truth), not 5 m away
        assert abs(engaged[0][1]) < 0.6
        steps = [abs(b[1] - a[1]) for a, b in itertools.pairwise(engaged)]
        assert max(steps) < 0.6  # no step: 5 m spread over blend_s = 1 s at 20 Hz is 0.25 m per message
        assert any(abs(n - 5.0) < 0.05 for _, n in engaged)  # converged onto PBVS
        # before switching back, GPS2 was brought to the GNSS (truth) position
        last_before_back = [n for t, n, _ in gps if t < t_back][-1]
        assert abs(last_before_back) < 0.6
        assert [p.msg.param_id for p in peer.messages("PARAM_SET")] == ["GPS_PRIMARY", "GPS_PRIMARY"]
        # Each switch is announced to the GCS, paced with the other event texts (one per 2 s).
        await wait_for(
            lambda: "PBVS handover: GPS_PRIMARY=0" in [r.msg.text for r in peer.messages("STATUSTEXT")], timeout_s=8.0
        )
        texts = [r.msg.text for r in peer.messages("STATUSTEXT")]
        assert "PBVS handover: GPS_PRIMARY=1" in texts


async def test_ekf_position_for_pointing_only_while_the_fc_navigates_on_pbvs():
    """The FC's EKF position, less the handover blend's offset, is given for pointing only while engaged."""
    profile = GnssProfile((GnssPoint(0.0, hdop=0.8), GnssPoint(0.6, hdop=15.0, h_acc_m=8.0)))
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD)
    async with link_and_peer(peer, mode="gps_input") as link:
        await wait_for(lambda: link.state == LinkState.UP and link._ekf_pos is not None, what="EKF position")
        assert link.output.ekf_position_on_pbvs(time.monotonic_ns()) is None  # on its own GNSS
        async with feeding(link, lambda t: estimate(t, d_north_m=5.0), 0.02):
            peer.set_profile(profile)
            await wait_for(lambda: peer.params.get("GPS_PRIMARY") == 1.0, timeout_s=5.0, what="GPS_PRIMARY=1")
            position = link.output.ekf_position_on_pbvs(time.monotonic_ns())
        assert position is not None
        # At the switch the EKF (the peer's: the truth) is 5 m south of PBVS and the blend's offset
        # is that 5 m: taken off, the position is PBVS's frame, where the landmark was seen from.
        n, e = _dist_to_truth_m(round(position[0] * 1e7), round(position[1] * 1e7))
        assert (n, e) == pytest.approx((5.0, 0.0), abs=0.6)


async def test_vision_handover_uses_ekf_source_set():
    profile = GnssProfile((GnssPoint(0.0), GnssPoint(0.5, fix_type=1)))
    peer = AutopilotPeer("udp:127.0.0.1:0", "ardupilot", GOOD, origin=GeoOrigin(*TRUTH))
    async with link_and_peer(peer, mode="vision_position") as link:
        await wait_for(lambda: link.origin is not None and link._ekf_pos is not None, what="origin")
        async with feeding(link, lambda t: estimate(t, d_east_m=-4.0), 0.02):
            peer.set_profile(profile)
            await wait_for(lambda: len(peer.commands(mavlink2.MAV_CMD_SET_EKF_SOURCE_SET)) >= 1, what="source set")
            await asyncio.sleep(0.3)
        cmd = peer.commands(mavlink2.MAV_CMD_SET_EKF_SOURCE_SET)[0]
        assert cmd.msg.param1 == 2.0
        await wait_for(
            lambda: "PBVS handover: EKF source set 2" in [r.msg.text for r in peer.messages("STATUSTEXT")],
            what="the switch announced",
        )
        first = next(r.msg for r in peer.messages("VISION_POSITION_ESTIMATE") if r.t_ns >= cmd.t_ns)
        assert abs(first.y) < 0.6  # starts at the EKF position, not 4 m west
        assert peer.messages("SET_GPS_GLOBAL_ORIGIN") == []  # the FC already had one
        assert link.health().engaged


async def test_fc_peer_subprocess_cli(tmp_path):
    record = tmp_path / "rx.jsonl"
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "pbvs_companion.cli.fc_peer", "--listen", "udp:127.0.0.1:0", "--autopilot", "px4",
        "--duration", "20", "--record", str(record),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    link = None
    try:
        line = (await asyncio.wait_for(proc.stdout.readline(), 15.0)).decode()
        assert line.startswith("listening on udp:127.0.0.1:")
        port = int(line.rsplit(":", 1)[1])
        link = FcLink(fast_config(f"udpout:127.0.0.1:{port}"))
        await link.start()
        await wait_for(lambda: link.autopilot.value == "px4", timeout_s=8.0, what="px4 over subprocess")
        await wait_for(lambda: record.exists() and '"msg": "COMMAND_LONG"' in record.read_text(), what="record")
        lines = [json.loads(ln) for ln in record.read_text().splitlines()]
        hb = next(d for d in lines if d["msg"] == "HEARTBEAT")
        assert (hb["type"], hb["autopilot"], hb["src_component"]) == (18, 8, 191)
    finally:
        if link is not None:
            await link.stop()
        proc.terminate()
        await proc.wait()

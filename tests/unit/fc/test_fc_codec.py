from __future__ import annotations

import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.errors import ConfigError
from pbvs_companion.fc.codec import MavCodec, load_signing_key, mavlink2, parse_signing_key, signing_timestamp

KEY = bytes(range(32))


def _hb() -> mavlink2.MAVLink_heartbeat_message:
    return mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)


def _frames(n: int, codec: MavCodec | None = None) -> list[bytes]:
    codec = codec or MavCodec(1, 1)
    out = []
    for i in range(n):
        out.append(codec.encode(mavlink2.MAVLink_system_time_message(1_700_000_000_000_000 + i, i)))
    return out


def test_mavlink2_frames_and_sequence():
    frames = _frames(3)
    assert all(f[0] == 0xFD for f in frames)
    assert [f[4] for f in frames] == [0, 1, 2]


def test_whole_frame_byte_at_a_time_and_joined():
    frames = _frames(5)
    whole = [MavCodec(2, 1).feed(f)[0] for f in frames]
    rx = MavCodec(2, 1)
    one_by_one = [m for f in frames for i in range(len(f)) for m in rx.feed(f[i : i + 1])]
    joined = MavCodec(2, 1).feed(b"".join(frames))
    for batch in (whole, one_by_one, joined):
        assert [m.time_boot_ms for m in batch] == [0, 1, 2, 3, 4]


def test_extension_fields_survive():
    tx, rx = MavCodec(1, 191), MavCodec(2, 1)
    msg = mavlink2.MAVLink_vision_position_estimate_message(
        1, 2.0, 3.0, 4.0, 0.0, 0.0, 0.0, [float(i) for i in range(21)], 7
    )
    got = rx.feed(tx.encode(msg))[0]
    assert got.reset_counter == 7
    assert list(got.covariance) == [float(i) for i in range(21)]


def test_garbage_counted_and_dropped():
    rx = MavCodec(2, 1)
    frames = _frames(2)
    bad = bytearray(frames[0])
    bad[-1] ^= 0xFF  # CRC
    msgs = rx.feed(b"\x00\x01garbage" + bytes(bad) + frames[1])
    assert [m.time_boot_ms for m in msgs] == [1]
    assert rx.counters.rx_bad_events >= 2
    assert rx.counters.rx_bad_bytes >= len(bad)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=600))
def test_fuzz_never_raises_and_resyncs(noise: bytes):
    rx = MavCodec(2, 1)
    rx.feed(noise)
    # After at most one maximal frame of padding a valid stream decodes again.
    frames = _frames(4)
    got = rx.feed(b"\x00" * 300 + b"".join(frames))
    assert len(got) >= 1
    assert got[-1].time_boot_ms == 3


def test_signing_accepts_signed_rejects_unsigned():
    ts = signing_timestamp(1_700_000_000 * 10**9)
    tx_signed, rx = MavCodec(1, 1), MavCodec(2, 1)
    tx_signed.enable_signing(KEY, 0, ts)
    rx.enable_signing(KEY, 0, ts)
    signed = tx_signed.encode(_hb())
    assert signed[2] & mavlink2.MAVLINK_IFLAG_SIGNED
    assert len(rx.feed(signed)) == 1
    unsigned = MavCodec(1, 1).encode(_hb())
    assert rx.feed(unsigned) == []
    assert rx.counters.rx_signature_rejected == 1
    wrong = MavCodec(1, 2)
    wrong.enable_signing(bytes(32), 0, ts)
    assert rx.feed(wrong.encode(_hb())) == []
    assert rx.counters.rx_signature_rejected == 2


def test_signing_timestamp_epoch():
    assert signing_timestamp(1_420_070_400 * 10**9) == 0
    assert signing_timestamp((1_420_070_400 + 1) * 10**9) == 100_000


def test_key_formats(tmp_path):
    assert parse_signing_key(KEY) == KEY
    assert parse_signing_key(KEY.hex().encode() + b"\n") == KEY
    assert len(parse_signing_key(b"my passphrase")) == 32
    path = tmp_path / "key"
    path.write_bytes(KEY)
    os.chmod(path, 0o600)
    assert load_signing_key(path) == KEY
    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="group/others"):
        load_signing_key(path)
    with pytest.raises(ConfigError, match="cannot read"):
        load_signing_key(tmp_path / "missing")

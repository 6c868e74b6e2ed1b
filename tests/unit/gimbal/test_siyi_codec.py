"""The SIYI SDK codec: vendor frames, round trips, the model table, the rate mapping, garbage and fuzz."""

from __future__ import annotations

import math
import random

from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.gimbal import siyi as s

EXAMPLES: list[s.Message] = [
    s.RequestFirmwareVersion(),
    s.RequestHardwareId(),
    s.RequestAttitude(),
    s.Rotate(100, -100),
    s.Rotate(-37, 5),
    s.SetPhotoFunction(s.PhotoFunction.FOLLOW_MODE),
    s.RequestStream(s.StreamType.ATTITUDE, 6),
    s.VehicleAttitude(123456, 0.25, -0.125, 3.0, 0.5, -0.5, 1.0),
    s.FirmwareVersion((0, 3, 1), (0, 2, 8), (1, 0, 0)),
    s.FirmwareVersion((0, 2, 1), (0, 1, 9), None),
    s.HardwareId(b"7312345678\x00\x00"),
    s.Attitude(-12.3, -45.6, 0.7, 10.0, -1999.9, 0.0),
    s.Attitude(135.0, 25.0, -1.5, -20.1, 8.0, 0.1),
    s.RotateAck(True),
    s.StreamAck(1),
]


def _ok(events: list[s.Event]) -> list[s.Message]:
    return [e for e in events if not isinstance(e, s.BadFrame)]


def test_crc_and_layout_match_the_vendors_heartbeat_frame() -> None:
    # SIYI's TCP heartbeat as published with their SDK: 55 66 01 01 00 00 00 00 00 59 8B.
    assert s.frame(0x00, b"\x00", seq=0, ctrl=1) == bytes.fromhex("55 66 01 01 00 00 00 00 00 59 8B")


def test_hardware_id_reply_from_the_manual_decodes() -> None:
    # The SIYI MK15 manual's 0x40 example shows the reply layout (CTRL 2, 12-byte ASCII id, seq 9).
    raw = bytes.fromhex("55 66 02 0C 00 09 00 40 36 38 30 31 31 33 30 31 31 31 00 00 7b 8b")
    assert s.frame(0x40, raw[8:-2], seq=9, ctrl=2) == raw
    # The same frame with the gimbal's 0x02 id decodes to a hardware id.
    (event,) = s.Decoder().feed(s.frame(0x02, b"6B0123456789", ctrl=2))
    assert event == s.HardwareId(b"6B0123456789")
    assert s.model_for(event).name == "ZR10"  # type: ignore[union-attr]


def test_every_message_round_trips() -> None:
    enc = s.Encoder()
    stream = b"".join(enc.encode(m) for m in EXAMPLES)
    assert s.Decoder().feed(stream) == EXAMPLES


def test_requests_ask_for_an_ack_and_replies_are_acks() -> None:
    enc = s.Encoder()
    assert enc.encode(s.RequestAttitude())[2] == s.CTRL_NEED_ACK
    assert enc.encode(s.Attitude(0, 0, 0, 0, 0, 0))[2] == s.CTRL_ACK_PACK


def test_attitude_wire_scaling_is_tenths_of_degrees_little_endian() -> None:
    data = s.encode_data(s.Attitude(-12.3, 45.6, 0.7, 1.0, -2.0, 3.0))[1]
    assert data == bytes.fromhex("85ff c801 0700 0a00 ecff 1e00")


def test_firmware_version_bytes_are_patch_minor_major() -> None:
    data = bytes((1, 2, 0, 0, 9, 1, 0, 0))  # camera v0.2.1, gimbal v0.1.9 (an A8 mini's 8 bytes)
    (event,) = s.Decoder().feed(s.frame(0x01, data, ctrl=2))
    assert event == s.FirmwareVersion((0, 2, 1), (0, 1, 9), None)


def test_sequence_wraps_at_16_bits() -> None:
    enc = s.Encoder(seq=0xFFFF)
    a, b = enc.encode(s.RequestAttitude()), enc.encode(s.RequestAttitude())
    assert (a[5:7], b[5:7]) == (b"\xff\xff", b"\x00\x00")


def test_model_table() -> None:
    names = {prefix: m.name for m in s.MODELS for prefix in m.hardware_ids}
    assert names == {
        "75": "A2 mini",
        "73": "A8 mini",
        "6B": "ZR10",
        "78": "ZR30",
        "83": "ZT6",
        "82": "ZT6",
        "7A": "ZT30",
    }
    assert s.model_for(s.HardwareId(b"7a0000000000")).name == "ZT30"  # type: ignore[union-attr]
    assert s.model_for(s.HardwareId(b"990000000000")) is None
    assert s.model_for(None) is None
    assert not s.UNKNOWN_MODEL.attitude_stream
    assert not s.UNKNOWN_MODEL.vehicle_attitude


def test_stream_codes() -> None:
    assert [s.stream_code_for(r) for r in (0.0, -1.0, math.nan, 1.0, 2.0, 20.0, 30.0, 50.0, 100.0, 500.0)] == [
        0,
        0,
        0,
        1,
        1,
        5,
        6,
        6,
        7,
        7,
    ]


def test_bad_values_are_refused_not_delivered() -> None:
    dec = s.Decoder()
    out = dec.feed(
        s.frame(0x07, bytes((101, 0)))  # rotation past 100
        + s.frame(0x0D, s._ATTITUDE.pack(3601, 0, 0, 0, 0, 0), ctrl=2)  # yaw past 360 deg
        + s.frame(0x25, bytes((1, 9)))  # no such frequency code
        + s.frame(0x0D, b"\x00" * 5, ctrl=2)  # wrong length
        + s.frame(0x7E, b"")  # unknown id
        + s.frame(0x0D, s._ATTITUDE.pack(1, 2, 3, 4, 5, 6), ctrl=2)
    )
    assert [type(e).__name__ for e in out] == ["BadFrame"] * 5 + ["Attitude"]
    c = dec.counters
    assert (c.value_errors, c.length_errors, c.unknown_ids, c.frames_ok, c.bad_frames) == (3, 1, 1, 1, 5)


def test_crc_error_drops_only_the_sync_and_keeps_the_next_frame() -> None:
    good = s.Encoder().encode(EXAMPLES[11])
    bad = bytearray(good)
    bad[10] ^= 0x01
    dec = s.Decoder()
    out = dec.feed(bytes(bad[:-3]) + good)  # a truncated, corrupt frame swallowing a good one
    assert _ok(out) == [EXAMPLES[11]]
    assert dec.counters.crc_errors == 1


def test_oversize_length_resyncs_at_once() -> None:
    dec = s.Decoder()
    out = dec.feed(b"\x55\x66\x01\xff\xff\x00\x00\x0d" + s.Encoder().encode(EXAMPLES[2]))
    assert _ok(out) == [EXAMPLES[2]]
    assert dec.counters.oversize == 1


def test_bytes_one_at_a_time() -> None:
    stream = b"".join(s.Encoder().encode(m) for m in EXAMPLES)
    dec = s.Decoder()
    out: list[s.Event] = []
    for b in stream:
        out += dec.feed(bytes((b,)))
    assert out == EXAMPLES


def test_encode_refuses_out_of_range() -> None:
    for bad in (s.Rotate(101, 0), s.Attitude(math.nan, 0, 0, 0, 0, 0), s.RequestStream(1, 8), s.HardwareId(b"73")):
        try:
            s.Encoder().encode(bad)
        except ValueError:
            continue
        raise AssertionError(f"encoded {bad!r}")


# --- the rate mapping ---------------------------------------------------------------------------
def test_rate_mapping_is_proportional_and_saturates() -> None:
    assert s.rate_to_scalar(45.0, 90.0) == 50
    assert s.rate_to_scalar(-90.0, 90.0) == -100
    assert s.rate_to_scalar(1e9, 90.0) == 100
    assert s.rate_to_scalar(-math.inf, 90.0) == -100
    assert s.rate_to_scalar(math.nan, 90.0) == 0
    assert s.rate_to_scalar(10.0, 0.0) == 0


@settings(max_examples=1000)
@given(
    rate=st.floats(allow_nan=True, allow_infinity=True),
    max_rate=st.floats(allow_nan=True, allow_infinity=True),
)
def test_rate_mapping_never_leaves_the_range(rate: float, max_rate: float) -> None:
    scalar = s.rate_to_scalar(rate, max_rate)
    assert isinstance(scalar, int)
    assert -100 <= scalar <= 100
    if scalar != 0:
        assert math.copysign(1, scalar) == math.copysign(1, rate)
    # Whatever the float, the scalar encodes.
    s.Encoder().encode(s.Rotate(scalar, -scalar))


@given(a=st.floats(-1e6, 1e6), b=st.floats(-1e6, 1e6), max_rate=st.floats(1e-3, 500.0))
def test_rate_mapping_is_monotonic(a: float, b: float, max_rate: float) -> None:
    lo, hi = sorted((a, b))
    assert s.rate_to_scalar(lo, max_rate) <= s.rate_to_scalar(hi, max_rate)


# --- fuzz ---------------------------------------------------------------------------------------
tenths = st.integers(-3600, 3600).map(lambda v: v / 10)
rates = st.integers(-20000, 20000).map(lambda v: v / 10)
messages = st.one_of(
    st.builds(s.Attitude, tenths, tenths, tenths, rates, rates, rates),
    st.builds(s.Rotate, st.integers(-100, 100), st.integers(-100, 100)),
    st.builds(s.RequestStream, st.integers(0, 255), st.integers(0, 7)),
    st.builds(s.HardwareId, st.binary(min_size=12, max_size=12)),
    st.just(s.RequestAttitude()),
    st.builds(s.StreamAck, st.integers(0, 255)),
)


@settings(max_examples=300)
@given(chunks=st.lists(st.binary(max_size=300), max_size=20))
def test_fuzz_arbitrary_bytes_never_raise_and_stay_bounded(chunks: list[bytes]) -> None:
    dec = s.Decoder()
    for chunk in chunks:
        assert isinstance(dec.feed(chunk), list)
        assert dec.buffered < s.MAX_FRAME_LEN
    out = dec.feed(b"\x00" * s.MAX_FRAME_LEN + s.Encoder().encode(EXAMPLES[2]))
    assert _ok(out)[-1:] == [EXAMPLES[2]]


@settings(max_examples=200)
@given(
    msgs=st.lists(messages, min_size=1, max_size=10),
    junk=st.lists(st.binary(max_size=80), min_size=1, max_size=10),
    chunk=st.integers(1, 64),
)
def test_fuzz_every_frame_between_garbage_is_recovered(msgs: list[s.Message], junk: list[bytes], chunk: int) -> None:
    enc = s.Encoder()
    stream = bytearray()
    for i, msg in enumerate(msgs):
        # No idle gap: a header forged by the junk that claims the real frame's bytes fails its CRC,
        # and the decoder drops only that sync, so it finds the real frame inside.
        stream += junk[i % len(junk)] + enc.encode(msg)
    # A forged header holds the frames it claims until its length is in; the line then idles.
    stream += b"\x00" * s.MAX_FRAME_LEN
    dec = s.Decoder()
    out: list[s.Event] = []
    for i in range(0, len(stream), chunk):
        out += dec.feed(stream[i : i + chunk])
        assert dec.buffered < s.MAX_FRAME_LEN
    assert [m for m in _ok(out) if m in msgs] == msgs


def test_one_mebibyte_of_random_bytes_with_frames_between() -> None:
    rng = random.Random(22)
    enc = s.Encoder()
    stream = bytearray()
    sent: list[s.Message] = []
    while len(stream) < 1 << 20:
        # Forged headers in the random bytes (0x55 0x66 about every 64 KiB, and junk ending in
        # half a sync) may claim the real frame's bytes; see the test above.
        stream += rng.randbytes(rng.randrange(0, 400))
        msg = s.Attitude(*(rng.randrange(-3600, 3601) / 10 for _ in range(3)), 0.0, 0.0, 0.0)
        stream += enc.encode(msg)
        sent.append(msg)
    stream += b"\x00" * s.MAX_FRAME_LEN
    dec = s.Decoder()
    out: list[s.Event] = []
    pos = 0
    while pos < len(stream):
        n = rng.randrange(1, 2048)
        out += dec.feed(stream[pos : pos + n])
        pos += n
        assert dec.buffered < s.MAX_FRAME_LEN
    got = [m for m in _ok(out) if isinstance(m, s.Attitude)]
    # Every sent frame is recovered, in order; a forged frame would need a 2^-16 CRC match and
    # also a valid attitude length, and is allowed only between them.
    it = iter(got)
    assert all(any(m == g for g in it) for m in sent)
    assert len(got) - len(sent) <= 2
    assert dec.counters.bytes_in == len(stream) >= 1 << 20

"""The gimbal codec: round trips, chunking, garbage, corruption and fuzz."""

from __future__ import annotations

import itertools
import math
import random
import struct
from binascii import crc_hqx

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.gimbal import protocol as p
from pbvs_companion.messages import AngleCommand, RateCommand

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(f32, f32, f32)
u32 = st.integers(0, 2**32 - 1)

messages = st.one_of(
    st.builds(p.WireImu, u32, vec3, vec3, vec3, f32),
    st.builds(p.WireBaro, u32, f32, f32),
    st.builds(p.WireJoints, u32, f32, f32, f32),
    st.builds(
        p.WireStatus,
        u32,
        st.integers(0, 255),
        st.integers(0, 0xFFFF),
        st.one_of(st.integers(0, 0xFFFE).map(float), st.just(math.inf)),
        st.integers(0, 0xFFFF),
    ),
    st.builds(RateCommand, f32, f32, f32),
    st.builds(AngleCommand, f32, f32, f32),
    st.builds(p.SetMode, st.integers(0, 255)),
)

EXAMPLES: list[p.Message] = [
    p.WireImu(123456, (0.5, -0.25, 9.75), (0.01171875, -0.5, 0.125), (30.5, -3.0, 29.75), 35.5),
    p.WireBaro(4_000_000_000, 101_325.0, 21.5),
    p.WireJoints(7, 0.5, -1.25, 0.0625),
    p.WireStatus(99, p.GimbalMode.RATE, p.ErrorFlag.COMMAND_TIMEOUT | p.ErrorFlag.AXIS_LIMIT, 200.0, 3),
    p.WireStatus(100, p.GimbalMode.HOLD, 0, math.inf, 0),
    RateCommand(0.25, -0.5, 0.0),
    AngleCommand(1.5, -0.75, 0.125),
    p.SetMode(p.GimbalMode.ANGLE),
]


def _ok(events: list[p.Event]) -> list[p.Event]:
    return [e for e in events if not isinstance(e, p.BadFrame)]


def test_crc_is_ccitt_false() -> None:
    # The standard check value of CRC-16/CCITT-FALSE.
    assert crc_hqx(b"123456789", 0xFFFF) == 0x29B1


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_whole_and_bytewise(msg: p.Message) -> None:
    data = p.encode(msg, seq=5)
    assert len(data) == p.HEADER_LEN + p.PAYLOAD_LEN[p.encode_payload(msg)[0]] + p.CRC_LEN
    assert p.Decoder().feed(data) == [msg]
    dec = p.Decoder()
    out: list[p.Event] = []
    for i in range(len(data)):
        out += dec.feed(data[i : i + 1])
        assert dec.buffered < p.MAX_FRAME_LEN
    assert out == [msg]
    assert dec.buffered == 0


@given(msg=messages, seq=st.integers(0, 255))
def test_round_trip_property(msg: p.Message, seq: int) -> None:
    assert p.Decoder().feed(p.encode(msg, seq)) == [msg]


@given(msgs=st.lists(messages, min_size=1, max_size=30), cuts=st.lists(st.integers(0, 3000), max_size=10))
def test_many_frames_joined_and_split_anywhere(msgs: list[p.Message], cuts: list[int]) -> None:
    enc = p.Encoder()
    stream = b"".join(enc.encode(m) for m in msgs)
    bounds = sorted({0, len(stream), *(c % (len(stream) + 1) for c in cuts)})
    dec = p.Decoder()
    out: list[p.Event] = []
    for a, b in itertools.pairwise(bounds):
        out += dec.feed(stream[a:b])
    assert out == msgs
    c = dec.counters
    assert c.frames_ok == len(msgs)
    assert c.bad_frames == 0
    assert c.seq_lost == 0
    assert c.garbage_bytes == 0


def test_garbage_between_frames_is_skipped_and_counted() -> None:
    rng = random.Random(7)
    enc = p.Encoder()
    stream = bytearray()
    garbage_total = 0
    for msg in EXAMPLES * 5:
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40))).replace(b"\xa5", b"\x00")
        garbage_total += len(junk)
        stream += junk + enc.encode(msg)
    dec = p.Decoder()
    out: list[p.Event] = []
    for i in range(0, len(stream), 13):
        out += dec.feed(stream[i : i + 13])
    assert out == EXAMPLES * 5
    assert dec.counters.garbage_bytes == garbage_total
    assert dec.counters.resyncs > 0


def test_sync_lookalikes_in_garbage_resync() -> None:
    good = p.encode(EXAMPLES[0])
    # A fake sync followed by a plausible length swallows the real frame; the CRC fails and the
    # decoder must rescan from just after the fake sync and still find the real frame.
    stream = b"\xa5\x5a\x30\x01" + good + p.encode(EXAMPLES[1], seq=1)
    out = p.Decoder().feed(stream)
    assert _ok(out) == [EXAMPLES[0], EXAMPLES[1]]


def test_truncated_frame_then_good_frame() -> None:
    first = p.encode(EXAMPLES[0], seq=0)
    second = p.encode(EXAMPLES[2], seq=1)
    # The decoder cannot know a frame was cut until enough later bytes arrive; then it must
    # recover every frame after the cut.
    tail = b"".join(p.encode(EXAMPLES[1], seq=2 + i) for i in range(3))
    for cut in range(1, len(first)):
        dec = p.Decoder()
        out = dec.feed(first[:cut]) + dec.feed(second) + dec.feed(tail)
        assert _ok(out) == [EXAMPLES[2], EXAMPLES[1], EXAMPLES[1], EXAMPLES[1]], cut


def test_oversize_length_is_rejected_without_waiting() -> None:
    bogus = p.SYNC + bytes((p.MAX_PAYLOAD_LEN + 1, 1, 1, 0))
    dec = p.Decoder()
    out = dec.feed(bogus + p.encode(EXAMPLES[1]))
    assert p.BadFrame(p.BadFrameReason.OVERSIZE) in out
    assert _ok(out) == [EXAMPLES[1]]
    assert dec.counters.oversize == 1
    with pytest.raises(ValueError, match="MAX_PAYLOAD_LEN"):
        p.frame(1, bytes(p.MAX_PAYLOAD_LEN + 1))


def test_every_single_bit_flip_is_caught() -> None:
    data = p.encode(EXAMPLES[0])
    for bit in range(len(data) * 8):
        corrupted = bytearray(data)
        corrupted[bit // 8] ^= 1 << (bit % 8)
        dec = p.Decoder()
        out = dec.feed(bytes(corrupted)) + dec.feed(p.encode(EXAMPLES[1], seq=1))
        assert EXAMPLES[0] not in out, bit
        # The next good frame always gets through, whatever the flip did to the length byte.
        assert _ok(out)[-1:] == [EXAMPLES[1]], bit


def test_crc_error_counted() -> None:
    data = bytearray(p.encode(EXAMPLES[3]))
    data[10] ^= 0xFF
    dec = p.Decoder()
    assert dec.feed(bytes(data)) == [p.BadFrame(p.BadFrameReason.CRC)]
    assert dec.counters.crc_errors == 1


@pytest.mark.parametrize(
    ("raw", "reason"),
    [
        (p.frame(0x7E, b"\x00" * 4), p.BadFrameReason.UNKNOWN_ID),
        (p.frame(p.MsgId.IMU, b"\x00" * 10), p.BadFrameReason.LENGTH),
        (p.frame(p.MsgId.BARO, struct.pack("<Iff", 1, math.nan, 20.0)), p.BadFrameReason.VALUE),
        (p.frame(p.MsgId.RATE_COMMAND, struct.pack("<3f", math.inf, 0, 0)), p.BadFrameReason.VALUE),
        (p.frame(p.MsgId.BARO, struct.pack("<Iff", 1, 1e5, 20.0), version=2), p.BadFrameReason.VERSION),
    ],
)
def test_well_framed_but_invalid(raw: bytes, reason: p.BadFrameReason) -> None:
    dec = p.Decoder()
    out = dec.feed(raw + p.encode(EXAMPLES[5], seq=1))
    assert [e.reason for e in out if isinstance(e, p.BadFrame)] == [reason]
    assert _ok(out) == [EXAMPLES[5]]
    assert dec.counters.bad_frames == 1


def test_sequence_gaps_are_counted_across_wrap() -> None:
    dec = p.Decoder()
    frames = [p.encode(EXAMPLES[1], seq=s & 0xFF) for s in (250, 251, 253, 254, 2)]
    dec.feed(b"".join(frames))
    # 252 missing (1), then 255, 0, 1 missing (3).
    assert dec.counters.seq_lost == 4


def test_encode_rejects_non_messages() -> None:
    with pytest.raises(TypeError):
        p.encode("hello")  # type: ignore[arg-type]


def test_encoder_sequences_wrap() -> None:
    enc = p.Encoder(seq=255)
    a, b = enc.encode(EXAMPLES[6]), enc.encode(EXAMPLES[6])
    assert (a[5], b[5]) == (255, 0)


def test_status_age_saturates() -> None:
    msg = p.WireStatus(1, 1, 0, 1e9, 0)
    (out,) = p.Decoder().feed(p.encode(msg))
    assert isinstance(out, p.WireStatus)
    assert out.command_age_ms == math.inf


@settings(max_examples=300)
@given(chunks=st.lists(st.binary(max_size=300), max_size=20))
def test_fuzz_arbitrary_bytes_never_raise_and_stay_bounded(chunks: list[bytes]) -> None:
    dec = p.Decoder()
    for chunk in chunks:
        events = dec.feed(chunk)
        assert isinstance(events, list)
        assert dec.buffered < p.MAX_FRAME_LEN
    # Whatever came before, a good frame after a full frame's worth of zeros decodes.
    out = dec.feed(b"\x00" * p.MAX_FRAME_LEN + p.encode(EXAMPLES[2]))
    assert _ok(out)[-1:] == [EXAMPLES[2]]


@settings(max_examples=200)
@given(
    msgs=st.lists(messages, min_size=1, max_size=10),
    junk=st.lists(st.binary(max_size=50), min_size=1, max_size=10),
)
def test_fuzz_frames_interleaved_with_garbage(msgs: list[p.Message], junk: list[bytes]) -> None:
    stream = bytearray()
    for i, msg in enumerate(msgs):
        # A zero gap after the junk: whatever half-frame the junk started ends in a CRC failure
        # or an oversize, never by swallowing more than MAX_FRAME_LEN bytes of the real frame.
        stream += junk[i % len(junk)] + b"\x00" * p.MAX_FRAME_LEN + p.encode(msg, seq=i)
    dec = p.Decoder()
    out: list[p.Event] = []
    for i in range(0, len(stream), 7):
        out += dec.feed(stream[i : i + 7])
        assert dec.buffered < p.MAX_FRAME_LEN
    decoded = _ok(out)
    # Random junk can forge a valid frame only with a 2^-16 CRC chance; hypothesis will not.
    assert [m for m in decoded if m in msgs] == msgs

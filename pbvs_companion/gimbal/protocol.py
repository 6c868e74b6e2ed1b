"""Sans-I/O codec of the STM32 gimbal serial protocol (docs/gimbal-protocol.md).

Bytes in, typed events out: :meth:`Decoder.feed` never raises on input bytes and never keeps more
than :data:`MAX_FRAME_LEN` bytes between calls; :func:`encode` turns a message into one frame.
Telemetry is stamped with the MCU clock (``t_mcu_us``, 32-bit, wrapping); the transport maps it
onto host time. No asyncio, no serial.
"""

from __future__ import annotations

import enum
import math
import struct
from binascii import crc_hqx
from dataclasses import dataclass

from pbvs_companion.messages import AngleCommand, RateCommand, Vec3

PROTOCOL_VERSION = 1
SYNC = b"\xa5\x5a"
HEADER_LEN = 6  # sync(2) len version id seq
CRC_LEN = 2
# Large enough for every message with room for growth, small enough that a corrupted length byte
# costs at most one short stall before the decoder resyncs.
MAX_PAYLOAD_LEN = 64
MAX_FRAME_LEN = HEADER_LEN + MAX_PAYLOAD_LEN + CRC_LEN
MCU_CLOCK_WRAP_US = 1 << 32
COMMAND_AGE_UNKNOWN = 0xFFFF  # wire value for "no rate command ever / older than 65.534 s"


class MsgId(enum.IntEnum):
    """Message ids: 0x01-0x7F gimbal to host, 0x81-0xFF host to gimbal."""

    IMU = 0x01
    BARO = 0x02
    JOINTS = 0x03
    STATUS = 0x04
    RATE_COMMAND = 0x81
    ANGLE_COMMAND = 0x82
    SET_MODE = 0x83


class GimbalMode(enum.IntEnum):
    """Controller mode reported in STATUS and set by SET_MODE."""

    OFF = 0  # motors unpowered, axes free
    HOLD = 1  # hold the current joint angles
    RATE = 2  # follow RATE_COMMAND; falls back to HOLD after the command timeout
    ANGLE = 3  # drive to the last ANGLE_COMMAND


class ErrorFlag(enum.IntFlag):
    """STATUS error bits."""

    NONE = 0
    COMMAND_TIMEOUT = 1 << 0  # no rate command within the timeout: holding still
    IMU_FAULT = 1 << 1
    MAG_FAULT = 1 << 2
    BARO_FAULT = 1 << 3
    AXIS_LIMIT = 1 << 4  # an axis sits on its mechanical stop
    OVER_TEMPERATURE = 1 << 5
    RX_ERRORS = 1 << 6  # the MCU dropped bad host frames since the last STATUS
    CLOCK_RESET = 1 << 7  # first STATUS after boot: the MCU clock restarted


@dataclass(frozen=True, slots=True)
class WireImu:
    """IMU sample as sent: camera frame, MCU time (µs, wraps at 2**32)."""

    t_mcu_us: int
    accel_m_s2: Vec3
    gyro_rad_s: Vec3
    mag_ut: Vec3
    temperature_c: float


@dataclass(frozen=True, slots=True)
class WireBaro:
    """Barometer sample as sent."""

    t_mcu_us: int
    pressure_pa: float
    temperature_c: float


@dataclass(frozen=True, slots=True)
class WireJoints:
    """Encoder angles (yaw, pitch, roll) as sent."""

    t_mcu_us: int
    yaw_rad: float
    pitch_rad: float
    roll_rad: float


@dataclass(frozen=True, slots=True)
class WireStatus:
    """Controller status as sent; ``command_age_ms`` is inf when unknown."""

    t_mcu_us: int
    mode: int
    error_flags: int
    command_age_ms: float
    rx_bad_frames: int


@dataclass(frozen=True, slots=True)
class SetMode:
    """Switch the gimbal controller to ``mode`` (a :class:`GimbalMode` value)."""

    mode: int


class BadFrameReason(enum.StrEnum):
    CRC = "crc"
    OVERSIZE = "oversize"
    VERSION = "version"
    UNKNOWN_ID = "unknown_id"
    LENGTH = "length"
    VALUE = "value"


@dataclass(frozen=True, slots=True)
class BadFrame:
    """A frame that was dropped; ``msg_id`` is None when the header itself was bad."""

    reason: BadFrameReason
    msg_id: int | None = None


WireTelemetry = WireImu | WireBaro | WireJoints | WireStatus
Command = RateCommand | AngleCommand | SetMode
Message = WireTelemetry | Command
Event = Message | BadFrame


@dataclass(frozen=True, slots=True)
class DecoderCounters:
    """Cumulative decoder counters (a snapshot)."""

    frames_ok: int = 0
    bytes_in: int = 0
    garbage_bytes: int = 0
    resyncs: int = 0
    crc_errors: int = 0
    oversize: int = 0
    version_errors: int = 0
    unknown_ids: int = 0
    length_errors: int = 0
    value_errors: int = 0
    seq_lost: int = 0

    @property
    def bad_frames(self) -> int:
        return (
            self.crc_errors
            + self.oversize
            + self.version_errors
            + self.unknown_ids
            + self.length_errors
            + self.value_errors
        )

    def __add__(self, other: DecoderCounters) -> DecoderCounters:
        return DecoderCounters(*(getattr(self, f) + getattr(other, f) for f in DecoderCounters.__dataclass_fields__))


_HEADER = struct.Struct("<2sBBBB")
_CRC = struct.Struct("<H")
_IMU = struct.Struct("<I10f")
_BARO = struct.Struct("<I2f")
_JOINTS = struct.Struct("<I3f")
_STATUS = struct.Struct("<IBBHHH")
_VEC3 = struct.Struct("<3f")
_MODE = struct.Struct("<B")

PAYLOAD_LEN: dict[int, int] = {
    MsgId.IMU: _IMU.size,
    MsgId.BARO: _BARO.size,
    MsgId.JOINTS: _JOINTS.size,
    MsgId.STATUS: _STATUS.size,
    MsgId.RATE_COMMAND: _VEC3.size,
    MsgId.ANGLE_COMMAND: _VEC3.size,
    MsgId.SET_MODE: _MODE.size,
}
_isfinite = math.isfinite


def _finite(values: tuple[float, ...]) -> bool:
    return all(map(_isfinite, values))


def _parse(msg_id: int, buf: bytes, off: int) -> Message | BadFrameReason:
    """Decode one payload that starts at ``buf[off]`` and has the right length for ``msg_id``."""
    if msg_id == MsgId.IMU:
        v = _IMU.unpack_from(buf, off)
        if not _finite(v[1:]):
            return BadFrameReason.VALUE
        return WireImu(v[0], (v[1], v[2], v[3]), (v[4], v[5], v[6]), (v[7], v[8], v[9]), v[10])
    if msg_id == MsgId.JOINTS:
        t, y, p, r = _JOINTS.unpack_from(buf, off)
        if not (_isfinite(y) and _isfinite(p) and _isfinite(r)):
            return BadFrameReason.VALUE
        return WireJoints(t, y, p, r)
    if msg_id == MsgId.BARO:
        t, pressure, temp = _BARO.unpack_from(buf, off)
        if not (_isfinite(pressure) and _isfinite(temp)):
            return BadFrameReason.VALUE
        return WireBaro(t, pressure, temp)
    if msg_id == MsgId.STATUS:
        t, mode, _reserved, flags, age, rx_bad = _STATUS.unpack_from(buf, off)
        return WireStatus(t, mode, flags, math.inf if age == COMMAND_AGE_UNKNOWN else float(age), rx_bad)
    if msg_id == MsgId.RATE_COMMAND:
        v = _VEC3.unpack_from(buf, off)
        if not _finite(v):
            return BadFrameReason.VALUE
        return RateCommand(*v)
    if msg_id == MsgId.ANGLE_COMMAND:
        v = _VEC3.unpack_from(buf, off)
        if not _finite(v):
            return BadFrameReason.VALUE
        return AngleCommand(*v)
    # SET_MODE: the only id left that PAYLOAD_LEN knows.
    return SetMode(buf[off])


class Decoder:
    """Incremental frame decoder: ``feed(bytes) -> list[event]``; never raises on input."""

    __slots__ = (
        "_buf",
        "_crc_errors",
        "_frames_ok",
        "_garbage",
        "_in_garbage",
        "_length_errors",
        "_next_seq",
        "_oversize",
        "_resyncs",
        "_seq_lost",
        "_total_in",
        "_unknown_ids",
        "_value_errors",
        "_version_errors",
    )

    def __init__(self) -> None:
        self._buf = b""
        self._next_seq: int | None = None
        self._in_garbage = False
        self._frames_ok = self._total_in = self._garbage = self._resyncs = 0
        self._crc_errors = self._oversize = self._version_errors = self._unknown_ids = 0
        self._length_errors = self._value_errors = self._seq_lost = 0

    @property
    def buffered(self) -> int:
        """Bytes held back for the next call (always < MAX_FRAME_LEN)."""
        return len(self._buf)

    @property
    def counters(self) -> DecoderCounters:
        return DecoderCounters(
            frames_ok=self._frames_ok,
            bytes_in=self._total_in,
            garbage_bytes=self._garbage,
            resyncs=self._resyncs,
            crc_errors=self._crc_errors,
            oversize=self._oversize,
            version_errors=self._version_errors,
            unknown_ids=self._unknown_ids,
            length_errors=self._length_errors,
            value_errors=self._value_errors,
            seq_lost=self._seq_lost,
        )

    def reset(self) -> None:
        """Forget buffered bytes and the sequence (after a reconnect); counters are kept."""
        self._buf = b""
        self._next_seq = None
        self._in_garbage = False

    def _skip(self, n: int) -> None:
        self._garbage += n
        if not self._in_garbage:
            self._in_garbage = True
            self._resyncs += 1

    def feed(self, data: bytes | bytearray | memoryview) -> list[Event]:
        """Consume ``data``; return the complete frames (and bad frames) it finished, in order."""
        self._total_in += len(data)
        buf = self._buf + bytes(data) if self._buf else bytes(data)
        events: list[Event] = []
        n = len(buf)
        pos = 0
        find = buf.find
        while True:
            start = find(SYNC, pos)
            if start < 0:
                # Keep a trailing first sync byte: its partner may come in the next call.
                keep = n - 1 if n > pos and buf[n - 1] == 0xA5 else n
                if keep > pos:
                    self._skip(keep - pos)
                pos = keep
                break
            if start > pos:
                self._skip(start - pos)
                pos = start
            if n - pos < HEADER_LEN:
                break
            length = buf[pos + 2]
            if length > MAX_PAYLOAD_LEN:
                self._oversize += 1
                events.append(BadFrame(BadFrameReason.OVERSIZE))
                self._skip(2)
                pos += 2
                continue
            end = pos + HEADER_LEN + length
            if n < end + CRC_LEN:
                break
            if crc_hqx(buf[pos + 2 : end], 0xFFFF) != (buf[end] | (buf[end + 1] << 8)):
                # Drop only the sync: the "frame" may be a truncated one swallowing a real frame.
                self._crc_errors += 1
                events.append(BadFrame(BadFrameReason.CRC))
                self._skip(2)
                pos += 2
                continue
            self._in_garbage = False
            version = buf[pos + 3]
            msg_id = buf[pos + 4]
            seq = buf[pos + 5]
            payload_at = pos + HEADER_LEN
            pos = end + CRC_LEN
            # A CRC-valid frame proves the byte stream is aligned, so the sequence counts here.
            if self._next_seq is not None and seq != self._next_seq:
                self._seq_lost += (seq - self._next_seq) & 0xFF
            self._next_seq = (seq + 1) & 0xFF
            if version != PROTOCOL_VERSION:
                self._version_errors += 1
                events.append(BadFrame(BadFrameReason.VERSION, msg_id))
                continue
            expected = PAYLOAD_LEN.get(msg_id)
            if expected is None:
                self._unknown_ids += 1
                events.append(BadFrame(BadFrameReason.UNKNOWN_ID, msg_id))
                continue
            if expected != length:
                self._length_errors += 1
                events.append(BadFrame(BadFrameReason.LENGTH, msg_id))
                continue
            result = _parse(msg_id, buf, payload_at)
            if isinstance(result, BadFrameReason):
                self._value_errors += 1
                events.append(BadFrame(result, msg_id))
                continue
            self._frames_ok += 1
            events.append(result)
        self._buf = buf[pos:]
        return events


def _clamp_u16(value: float) -> int:
    if not math.isfinite(value) or value >= COMMAND_AGE_UNKNOWN:
        return COMMAND_AGE_UNKNOWN
    return max(0, round(value))


def encode_payload(message: Message) -> tuple[int, bytes]:
    """``(msg_id, payload)`` of a message; raises TypeError/struct.error on a non-message or bad value."""
    if isinstance(message, WireImu):
        return MsgId.IMU, _IMU.pack(
            message.t_mcu_us % MCU_CLOCK_WRAP_US,
            *message.accel_m_s2,
            *message.gyro_rad_s,
            *message.mag_ut,
            message.temperature_c,
        )
    if isinstance(message, WireBaro):
        return MsgId.BARO, _BARO.pack(message.t_mcu_us % MCU_CLOCK_WRAP_US, message.pressure_pa, message.temperature_c)
    if isinstance(message, WireJoints):
        return MsgId.JOINTS, _JOINTS.pack(
            message.t_mcu_us % MCU_CLOCK_WRAP_US, message.yaw_rad, message.pitch_rad, message.roll_rad
        )
    if isinstance(message, WireStatus):
        return MsgId.STATUS, _STATUS.pack(
            message.t_mcu_us % MCU_CLOCK_WRAP_US,
            message.mode,
            0,
            message.error_flags & 0xFFFF,
            _clamp_u16(message.command_age_ms),
            message.rx_bad_frames & 0xFFFF,
        )
    if isinstance(message, RateCommand):
        return MsgId.RATE_COMMAND, _VEC3.pack(message.yaw_rate_rad_s, message.pitch_rate_rad_s, message.roll_rate_rad_s)
    if isinstance(message, AngleCommand):
        return MsgId.ANGLE_COMMAND, _VEC3.pack(message.yaw_rad, message.pitch_rad, message.roll_rad)
    if isinstance(message, SetMode):
        return MsgId.SET_MODE, _MODE.pack(message.mode)
    raise TypeError(f"not a gimbal protocol message: {type(message).__name__}")


def frame(msg_id: int, payload: bytes, seq: int = 0, version: int = PROTOCOL_VERSION) -> bytes:
    """Wrap a raw payload in a frame (also used by tests to build deliberately odd frames)."""
    if len(payload) > MAX_PAYLOAD_LEN:
        raise ValueError(f"payload of {len(payload)} bytes exceeds MAX_PAYLOAD_LEN={MAX_PAYLOAD_LEN}")
    body = bytes((len(payload), version & 0xFF, msg_id & 0xFF, seq & 0xFF)) + payload
    return SYNC + body + _CRC.pack(crc_hqx(body, 0xFFFF))


def encode(message: Message, seq: int = 0) -> bytes:
    """One complete frame carrying ``message`` with sequence number ``seq`` (mod 256)."""
    msg_id, payload = encode_payload(message)
    return frame(msg_id, payload, seq)


class Encoder:
    """Encodes messages with a running sequence number, as every sender must."""

    __slots__ = ("seq",)

    def __init__(self, seq: int = 0) -> None:
        self.seq = seq & 0xFF

    def encode(self, message: Message) -> bytes:
        data = encode(message, self.seq)
        self.seq = (self.seq + 1) & 0xFF
        return data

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
from typing import ClassVar

from pbvs_companion.gimbal.framing import (
    CRC_LEN,
    SEQ_LOST,
    BadFrame,
    BadFrameReason,
    FramedDecoder,
    FrameFormat,
    FramingCounters,
    framed_feed,
)
from pbvs_companion.messages import AngleCommand, RateCommand, Vec3

PROTOCOL_VERSION = 1
SYNC = b"\xa5\x5a"
HEADER_LEN = 6  # sync(2) len version id seq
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


WireTelemetry = WireImu | WireBaro | WireJoints | WireStatus
Command = RateCommand | AngleCommand | SetMode
Message = WireTelemetry | Command
Event = Message | BadFrame


@dataclass(frozen=True, slots=True)
class DecoderCounters(FramingCounters):
    """Cumulative decoder counters (a snapshot)."""

    _BAD_FIELDS: ClassVar[tuple[str, ...]] = (*FramingCounters._BAD_FIELDS, "version_errors")

    version_errors: int = 0
    seq_lost: int = 0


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


class Decoder(FramedDecoder[DecoderCounters, Event]):
    """The STM32 decoder (a :class:`FramedDecoder`): counts the sequence numbers lost between
    CRC-valid frames and drops frames of another protocol version."""

    __slots__ = ("_next_seq",)
    COUNTERS = DecoderCounters

    def __init__(self) -> None:
        super().__init__()
        self._next_seq: int | None = None

    def reset(self) -> None:
        """Forget buffered bytes and the sequence (after a reconnect); counters are kept."""
        super().reset()
        self._next_seq = None

    def _frame_event(self, buf: bytes, pos: int, end: int) -> Message | BadFrameReason:
        msg_id = buf[pos + 4]
        seq = buf[pos + 5]
        # A CRC-valid frame proves the byte stream is aligned, so the sequence counts here.
        if self._next_seq is not None and seq != self._next_seq:
            self._counts[SEQ_LOST] += (seq - self._next_seq) & 0xFF
        self._next_seq = (seq + 1) & 0xFF
        if buf[pos + 3] != PROTOCOL_VERSION:
            return BadFrameReason.VERSION
        expected = PAYLOAD_LEN.get(msg_id)
        if expected is None:
            return BadFrameReason.UNKNOWN_ID
        if expected != end - pos - HEADER_LEN:
            return BadFrameReason.LENGTH
        return _parse(msg_id, buf, pos + HEADER_LEN)

    feed = framed_feed(
        FrameFormat(SYNC, HEADER_LEN, 2, 0xFF, 4, MAX_PAYLOAD_LEN, 2, 0xFFFF),
        _frame_event,
    )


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

"""The sync-word framing both gimbal serial protocols share (STM32: gimbal/protocol.py, SIYI: gimbal/siyi.py).

A frame is a two-byte sync, a header holding the data length, the data and a CRC16-CCITT (LE) after
it. :class:`FramedDecoder` holds the buffer and the counters, :func:`framed_feed` builds its scan
(resync on garbage, oversize and CRC errors, hold back an incomplete frame); a protocol supplies its
:class:`FrameFormat` and the function that turns one CRC-valid frame into a message or a bad-frame reason.
Sans-I/O.
"""

from __future__ import annotations

import enum
from binascii import crc_hqx
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Generic, NamedTuple, TypeVar

CRC_LEN = 2  # a CRC16-CCITT, little-endian, after the data
# Indices into FramedDecoder._counts: the field order of FramingCounters (then DecoderCounters).
FRAMES_OK, BYTES_IN, GARBAGE, RESYNCS, CRC, OVERSIZE, UNKNOWN_ID, LENGTH, VALUE, VERSION, SEQ_LOST = range(11)


class BadFrameReason(enum.StrEnum):
    CRC = "crc"
    OVERSIZE = "oversize"
    VERSION = "version"  # the STM32 protocol's version byte; SIYI frames have none
    UNKNOWN_ID = "unknown_id"
    LENGTH = "length"
    VALUE = "value"


@dataclass(frozen=True, slots=True)
class BadFrame:
    """A frame that was dropped; ``msg_id`` (SIYI: the command id) is None when the header itself was bad."""

    reason: BadFrameReason
    msg_id: int | None = None


_BAD_COUNTER = {
    BadFrameReason.CRC: CRC,
    BadFrameReason.OVERSIZE: OVERSIZE,
    BadFrameReason.VERSION: VERSION,
    BadFrameReason.UNKNOWN_ID: UNKNOWN_ID,
    BadFrameReason.LENGTH: LENGTH,
    BadFrameReason.VALUE: VALUE,
}


@dataclass(frozen=True, slots=True)
class FramingCounters:
    """Cumulative decoder counters (a snapshot); ``a + b`` adds them field by field."""

    _BAD_FIELDS: ClassVar[tuple[str, ...]] = ("crc_errors", "oversize", "unknown_ids", "length_errors", "value_errors")

    frames_ok: int = 0
    bytes_in: int = 0
    garbage_bytes: int = 0
    resyncs: int = 0
    crc_errors: int = 0
    oversize: int = 0
    unknown_ids: int = 0
    length_errors: int = 0
    value_errors: int = 0

    @property
    def bad_frames(self) -> int:
        return sum(getattr(self, name) for name in self._BAD_FIELDS)

    def __add__(self, other: Any) -> Any:
        if type(other) is not type(self):
            return NotImplemented
        return type(self)(*(getattr(self, f.name) + getattr(other, f.name) for f in fields(self)))


class FrameFormat(NamedTuple):
    """Where a protocol keeps what the scan needs; offsets are from the first sync byte."""

    sync: bytes
    header_len: int
    length_at: int  # the data length is the uint16 LE here, masked with length_mask
    length_mask: int  # 0xFF for a one-byte length field
    id_at: int  # the message id byte
    max_data_len: int
    crc_from: int  # the CRC covers buf[pos + crc_from : end of data]
    crc_init: int


CountersT = TypeVar("CountersT", bound=FramingCounters)
EventT = TypeVar("EventT")


class FramedDecoder(Generic[CountersT, EventT]):
    """Incremental decoder: ``feed(bytes) -> list[event]``; never raises on input and keeps fewer
    than one frame's bytes between calls. A subclass sets ``COUNTERS`` and ``feed = framed_feed(...)``."""

    __slots__ = ("_buf", "_counts", "_in_garbage")
    COUNTERS: ClassVar[type[Any]]  # CountersT

    def __init__(self) -> None:
        self._buf = b""
        self._in_garbage = False
        self._counts = [0] * len(fields(self.COUNTERS))

    @property
    def buffered(self) -> int:
        """Bytes held back for the next call."""
        return len(self._buf)

    @property
    def counters(self) -> CountersT:
        return self.COUNTERS(*self._counts)

    def reset(self) -> None:
        """Forget buffered bytes (after a reconnect); counters are kept."""
        self._buf = b""
        self._in_garbage = False

    def _skip(self, n: int) -> None:
        self._counts[GARBAGE] += n
        if not self._in_garbage:
            self._in_garbage = True
            self._counts[RESYNCS] += 1


FrameEvent = Callable[[Any, bytes, int, int], Any]


def framed_feed(
    fmt: FrameFormat, frame_event: FrameEvent
) -> Callable[[Any, bytes | bytearray | memoryview], list[Any]]:
    """The ``feed`` method of a :class:`FramedDecoder` subclass for the frames of ``fmt``.

    ``frame_event(self, buf, pos, end)`` turns the CRC-valid frame at ``buf[pos:end]`` (CRC excluded)
    into a message or a :class:`BadFrameReason`, which the scan turns into
    ``BadFrame(reason, buf[pos + fmt.id_at])``. Built as a closure so that the hot loop reads the
    format from cells, not attributes: one frame is a few microseconds and the decoders are benched.
    """
    sync, header_len, length_at, length_mask, id_at, max_data_len, crc_from, crc_init = fmt
    sync_first = sync[0]

    def feed(self: Any, data: bytes | bytearray | memoryview) -> list[Any]:
        """Consume ``data``; return the frames (and bad frames) it completed, in order."""
        counts = self._counts
        counts[BYTES_IN] += len(data)
        buf = data if type(data) is bytes else bytes(data)
        if self._buf:
            buf = self._buf + buf
        events: list[Any] = []
        n = len(buf)
        pos = 0
        find = buf.find
        while True:
            start = find(sync, pos)
            if start < 0:
                # Keep a trailing first sync byte: its partner may come in the next call.
                keep = n - 1 if n > pos and buf[n - 1] == sync_first else n
                if keep > pos:
                    self._skip(keep - pos)
                pos = keep
                break
            if start > pos:
                self._skip(start - pos)
                pos = start
            if n - pos < header_len:
                break
            length = (buf[pos + length_at] | (buf[pos + length_at + 1] << 8)) & length_mask
            if length > max_data_len:
                counts[OVERSIZE] += 1
                events.append(BadFrame(BadFrameReason.OVERSIZE))
                self._skip(2)
                pos += 2
                continue
            end = pos + header_len + length
            if n < end + CRC_LEN:
                break
            if crc_hqx(buf[pos + crc_from : end], crc_init) != (buf[end] | (buf[end + 1] << 8)):
                # Drop only the sync: the "frame" may be a truncated one swallowing a real frame.
                counts[CRC] += 1
                events.append(BadFrame(BadFrameReason.CRC))
                self._skip(2)
                pos += 2
                continue
            self._in_garbage = False
            result = frame_event(self, buf, pos, end)
            if result.__class__ is BadFrameReason:
                counts[_BAD_COUNTER[result]] += 1
                result = BadFrame(result, buf[pos + id_at])
            else:
                counts[FRAMES_OK] += 1
            pos = end + CRC_LEN
            events.append(result)
        self._buf = buf[pos:]
        return events

    return feed

"""Sans-I/O MAVLink 2 codec: pymavlink's ``MAVLink`` object used purely as a parser/packer.

Bytes go in through :meth:`MavCodec.feed`, decoded messages come out; :meth:`MavCodec.encode`
packs one message (signed when signing is enabled). Nothing here touches a socket or a clock:
the signing timestamp is passed in. Garbage is counted and dropped, never raised.
"""

from __future__ import annotations

import hashlib
import os
import string
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# Extension fields (GPS_INPUT yaw, VPE covariance/reset_counter) are only packed under MAVLink 2.
os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from pbvs_companion.errors import ConfigError

MAVLinkMessage = mavlink2.MAVLink_message

# MAVLink signing timestamps count 10 us units since 2015-01-01T00:00:00Z.
SIGNING_EPOCH_UNIX_S = 1_420_070_400
SIGNING_KEY_LEN = 32
# A peer cannot make the parser hold more than one maximal v2 frame (280 bytes) before resyncing.
MAX_FRAME_LEN = 280
# A datagram from an address that is not the link's peer is parsed this far, for a heartbeat.
MAX_ISOLATED_BYTES = 2048


class _MAVLink(mavlink2.MAVLink):
    """pymavlink's parser with the signature checked before the stream's timestamp is recorded.

    pymavlink records a signed frame's timestamp as its stream's newest before it checks the
    signature: one forged frame with a timestamp far ahead (no key needed) would make every genuine
    frame of that stream "old", and cut the FC off.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        assert key is not None
        if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            return False
        return bool(super().check_signature(msgbuf, srcSystem, srcComponent))


@dataclass(slots=True)
class CodecCounters:
    """Receive-side counters of one codec."""

    rx_messages: int = 0
    rx_bad_events: int = 0
    rx_bad_bytes: int = 0
    rx_signature_rejected: int = 0


def signing_timestamp(unix_ns: int) -> int:
    """MAVLink signing timestamp (10 us units since 2015-01-01) for a wall-clock time."""
    return max(0, (unix_ns // 1000 - SIGNING_EPOCH_UNIX_S * 1_000_000) // 10)


def parse_signing_key(data: bytes) -> bytes:
    """Turn a key file's bytes into the 32-byte secret.

    Accepted: 32 raw bytes; 64 hex digits; otherwise a passphrase, hashed with SHA-256 as MAVProxy's
    ``signing setup`` does.
    """
    if len(data) == SIGNING_KEY_LEN:
        return bytes(data)
    text = data.decode("utf-8", errors="replace").strip()
    if len(text) == 2 * SIGNING_KEY_LEN and all(c in string.hexdigits for c in text):
        return bytes.fromhex(text)
    if not text:
        raise ValueError("empty signing key")
    return hashlib.sha256(text.encode("utf-8")).digest()


def load_signing_key(path: Path) -> bytes:
    """Read a signing key file that only its owner may read; ConfigError otherwise."""
    key_path = "fc.signing_key_file"
    try:
        mode = path.stat().st_mode
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError([(key_path, f"cannot read {path}: {exc.strerror}")]) from None
    if mode & 0o077:
        raise ConfigError([(key_path, f"{path} is readable by group/others (chmod 600 it)")])
    try:
        return parse_signing_key(data)
    except ValueError as exc:
        raise ConfigError([(key_path, str(exc))]) from None


class MavCodec:
    """One MAVLink 2 endpoint's parser/packer state (sequence numbers, signing streams)."""

    def __init__(self, source_system: int, source_component: int) -> None:
        self.mav = _MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self._isolated: _MAVLink | None = None
        self.counters = CodecCounters()
        self.last_bad_reason = ""

    def enable_signing(
        self, key: bytes, link_id: int, timestamp: int, allow_unsigned_ids: frozenset[int] = frozenset()
    ) -> None:
        """Sign everything sent and reject unsigned/badly signed input (except ``allow_unsigned_ids``)."""
        if len(key) != SIGNING_KEY_LEN:
            raise ValueError("signing key must be 32 bytes")
        signing = self.mav.signing
        signing.secret_key = bytes(key)
        signing.link_id = link_id
        signing.timestamp = max(signing.timestamp, timestamp)
        signing.sign_outgoing = True
        signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allow_unsigned_ids

    def set_source_system(self, source_system: int) -> None:
        self.mav.srcSystem = source_system

    def feed(self, data: bytes) -> list[Any]:
        """Parse bytes; return the valid messages. Bad frames are counted, never raised."""
        out: list[Any] = []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception as exc:  # a codec bug or exotic garbage must not kill the reader
            self.counters.rx_bad_events += 1
            self.counters.rx_bad_bytes += self.mav.buf_len()
            self.last_bad_reason = f"parser error: {exc}"
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
            return out
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                reason = str(getattr(msg, "reason", ""))
                self.last_bad_reason = reason
                if "signature" in reason:
                    self.counters.rx_signature_rejected += 1
                else:
                    self.counters.rx_bad_events += 1
                    self.counters.rx_bad_bytes += len(msg.data)
                continue
            self.counters.rx_messages += 1
            out.append(msg)
        return out

    def isolated_messages(self, data: bytes) -> list[Any]:
        """The valid messages of one datagram parsed on its own: this codec's buffer, sequence and
        signing replay state are untouched (signatures are checked against a copy of them)."""
        probe = self._isolated
        if probe is None:
            probe = self._isolated = _MAVLink(None, srcSystem=self.mav.srcSystem, srcComponent=self.mav.srcComponent)
            probe.robust_parsing = True
        probe.buf = bytearray()
        probe.buf_index = 0
        probe.expected_length = mavlink2.HEADER_LEN_V1 + 2
        ours, theirs = self.mav.signing, probe.signing
        theirs.secret_key = ours.secret_key
        theirs.allow_unsigned_callback = ours.allow_unsigned_callback
        theirs.timestamp = ours.timestamp
        theirs.stream_timestamps = dict(ours.stream_timestamps)
        try:
            msgs = probe.parse_buffer(data[:MAX_ISOLATED_BYTES]) or []
        except Exception:  # exotic garbage: nothing valid in it
            return []
        return [m for m in msgs if m.get_type() != "BAD_DATA"]

    def encode(self, msg: MAVLinkMessage) -> bytes:
        """Pack one message as MAVLink 2 (signed if enabled), advancing the sequence number."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(buf)

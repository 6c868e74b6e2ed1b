"""asyncio byte transports for the FC endpoint strings: serial, udpin, udpout, tcp (client).

Each transport only moves bytes: ``on_bytes(data)`` for everything received from its peer,
``on_lost(exc)`` when a stream (TCP/serial) closes. UDP has no connection to lose; the link judges
it by data.

A ``udpin`` endpoint is bound to one peer: datagrams from any other address are counted
(``rx_foreign``) and dropped, never parsed into the link's state. Which sender becomes the peer
is the link's decision (``accept_peer``: a valid, and with signing a signed, autopilot heartbeat,
while the link has no live peer); the transport only asks it. A ``udpout`` socket is connected,
so the kernel already drops what its peer did not send.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from pbvs_companion.errors import InputError, LinkError

log = logging.getLogger(__name__)

Kind = Literal["serial", "udpin", "udpout", "tcp"]
DEFAULT_BAUD = 57600
# MAVLink stacks send datagrams of at most an Ethernet MTU; a larger one is a flood, and parsing
# 64 kB of frames would hold the event loop (and the gimbal's IMU) for tens of milliseconds.
MAX_DATAGRAM_BYTES = 4096
AcceptPeer = Callable[[bytes, tuple[str, int]], bool]
# A stream (TCP, serial) read is parsed this much per event-loop pass: TCP hands over up to 256 kB
# at once, whose frames would hold the loop (and the gimbal's IMU) for a quarter of a second. The
# rest waits its turn; past MAX_STREAM_BACKLOG the transport stops reading (TCP's window then
# slows the sender; a UART's flood is dropped by the kernel), counted in ``rx_paused``.
MAX_READ_CHUNK = 4096
MAX_STREAM_BACKLOG = 65536


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed endpoint: ``kind`` and host/port, or a serial device and baud rate."""

    kind: Kind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_endpoint(text: str) -> Endpoint:
    """``serial:/dev/ttyAMA0:921600``, ``udpin:192.168.1.2:14550``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``."""
    kind, _, rest = text.partition(":")
    if kind == "serial":
        device, _, baud = rest.rpartition(":")
        if not device or not baud.isdigit():
            device, baud = rest, str(DEFAULT_BAUD)
        if not device:
            raise InputError(f"bad endpoint {text!r}: no serial device")
        return Endpoint("serial", device=device, baud=int(baud))
    if kind in ("udpin", "udpout", "tcp"):
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise InputError(f"bad endpoint {text!r}: expected {kind}:HOST:PORT")
        return Endpoint(kind, host=host, port=int(port))  # type: ignore[arg-type]
    raise InputError(f"bad endpoint {text!r}: kind must be serial, udpin, udpout or tcp")


class _Datagram(asyncio.DatagramProtocol):
    def __init__(self, owner: ByteTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.owner._datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the FC is not up: expected on udpout, not fatal.
        self.owner.tx_errors += 1


class _Stream(asyncio.Protocol):
    def __init__(self, owner: ByteTransport) -> None:
        self.owner = owner

    def data_received(self, data: bytes) -> None:
        self.owner._stream_data(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.owner._lost(exc)


class ByteTransport:
    """One open endpoint. ``open()`` raises LinkError if it cannot be opened."""

    def __init__(
        self,
        endpoint: Endpoint,
        on_bytes: Callable[[bytes], None],
        on_lost: Callable[[Exception | None], None] | None = None,
        accept_peer: AcceptPeer | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.on_bytes = on_bytes
        self.on_lost = on_lost
        # udpin: whether a datagram from a new address makes that address the peer. Without it the
        # first sender is the peer for good.
        self.accept_peer = accept_peer
        self.tx_errors = 0
        self.tx_dropped_no_peer = 0
        self.rx_foreign = 0
        self.rx_oversize = 0
        self.rx_paused = 0
        self.rebinds = 0
        self._backlog = bytearray()
        self._draining = False
        self._reading_paused = False
        self._transport: asyncio.BaseTransport | None = None
        self._peer_addr: tuple[str, int] | None = None
        self._closing = False

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        self._closing = False
        try:
            if ep.kind == "udpin":
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), local_addr=(ep.host, ep.port)
                )
            elif ep.kind == "udpout":
                self._peer_addr = (ep.host, ep.port)
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), remote_addr=(ep.host, ep.port)
                )
            elif ep.kind == "tcp":
                self._transport, _ = await loop.create_connection(lambda: _Stream(self), ep.host, ep.port)
            else:
                import serial_asyncio_fast

                self._transport, _ = await serial_asyncio_fast.create_serial_connection(
                    loop, lambda: _Stream(self), ep.device, baudrate=ep.baud
                )
        except (OSError, ValueError) as exc:
            self._transport = None
            raise LinkError(f"cannot open {ep}: {exc}") from exc

    def _datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        if len(data) > MAX_DATAGRAM_BYTES:
            self.rx_oversize += 1
            return
        if self.endpoint.kind == "udpin" and addr != self._peer_addr:
            accept = self.accept_peer
            if (accept is None and self._peer_addr is not None) or (accept is not None and not accept(data, addr)):
                self.rx_foreign += 1
                return
            if self._peer_addr is not None:
                self.rebinds += 1
                log.warning("FC udpin peer moved from %s:%d to %s:%d", *self._peer_addr, *addr)
            self._peer_addr = addr
        self.on_bytes(data)

    def _stream_data(self, data: bytes) -> None:
        if not self._backlog and len(data) <= MAX_READ_CHUNK:
            self.on_bytes(data)
            return
        self._backlog += data
        if not self._draining:
            self._draining = True
            asyncio.get_running_loop().call_soon(self._drain)
        if len(self._backlog) > MAX_STREAM_BACKLOG and not self._reading_paused:
            self._set_reading(paused=True)

    def _drain(self) -> None:
        chunk = bytes(self._backlog[:MAX_READ_CHUNK])
        del self._backlog[:MAX_READ_CHUNK]
        if self._transport is not None:
            self.on_bytes(chunk)
        if self._backlog and self._transport is not None:
            asyncio.get_running_loop().call_soon(self._drain)
        else:
            self._backlog.clear()
            self._draining = False
        if self._reading_paused and len(self._backlog) < MAX_STREAM_BACKLOG // 2:
            self._set_reading(paused=False)

    def _set_reading(self, *, paused: bool) -> None:
        transport = self._transport
        self._reading_paused = paused
        if transport is None:
            return
        if paused:
            self.rx_paused += 1
        try:
            if paused:
                transport.pause_reading()  # type: ignore[attr-defined]
            else:
                transport.resume_reading()  # type: ignore[attr-defined]
        except (AttributeError, NotImplementedError, RuntimeError):
            pass

    def _lost(self, exc: Exception | None) -> None:
        self._transport = None
        if not self._closing and self.on_lost is not None:
            self.on_lost(exc)

    def write(self, data: bytes) -> bool:
        """Send bytes; False (counted) if the link is down or has no peer yet. Never blocks."""
        transport = self._transport
        if transport is None or transport.is_closing():
            self.tx_errors += 1
            return False
        try:
            if self.endpoint.kind in ("udpin", "udpout"):
                if self.endpoint.kind == "udpout":
                    transport.sendto(data)  # type: ignore[attr-defined]
                elif self._peer_addr is None:
                    self.tx_dropped_no_peer += 1
                    return False
                else:
                    transport.sendto(data, self._peer_addr)  # type: ignore[attr-defined]
            else:
                transport.write(data)  # type: ignore[attr-defined]
        except OSError:
            self.tx_errors += 1
            return False
        return True

    def close(self) -> None:
        self._closing = True
        if self._transport is not None:
            self._transport.close()
            self._transport = None

"""The emulated peers' UDP endpoint (the FC test peer's, the SIYI emulator's): bound on a local
address (port 0: any free one), it answers whoever sent to it last (docs/simulator.md)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any


class ReplyUdp(asyncio.DatagramProtocol):
    """Datagrams in to ``on_bytes``; :meth:`send` goes to the last sender (or the address set in
    :attr:`peer` before anything came). ``on_error`` gets the socket's send errors."""

    def __init__(self, on_bytes: Callable[[bytes], None], on_error: Callable[[Exception], None] | None = None) -> None:
        self._on_bytes = on_bytes
        self._on_error = on_error
        self.peer: Any = None
        self._transport: asyncio.DatagramTransport | None = None

    async def open(self, host: str, port: int) -> int:
        """Bind ``host:port``; returns the port bound. OSError as the socket raises it."""
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=(host, port))
        return int(self._transport.get_extra_info("sockname")[1])

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def send(self, data: bytes) -> bool:
        """Send ``data`` to the peer; False when the endpoint is closed or has no peer yet."""
        if self._transport is None or self.peer is None:
            return False
        self._transport.sendto(data, self.peer)
        return True

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.peer = addr
        self._on_bytes(data)

    def error_received(self, exc: Exception) -> None:
        if self._on_error is not None:
            self._on_error(exc)


__all__ = ["ReplyUdp"]

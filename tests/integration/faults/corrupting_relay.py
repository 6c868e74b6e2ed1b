"""Relays that corrupt a fraction of the bytes between a device and the daemon, both ways.

:class:`PtyRelay` sits between the gimbal emulator's pty and a new pty the daemon opens;
:class:`UdpRelay` between the daemon's ``udpout:`` socket and the autopilot test peer. Each byte
is bit-flipped, preceded by a random byte, or dropped (a third each) with probability ``rate``,
independently (``burst_bytes=1``), or in bursts of that mean length covering the same fraction
of the bytes: what a marginal cable, a noisy radio or a motor's interference does.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import random
import tty
from dataclasses import dataclass, field


@dataclass(slots=True)
class Corruptor:
    """Corrupts about ``rate`` of the bytes it is given; counts what it did."""

    rate: float
    rng: random.Random
    burst_bytes: float = 1.0
    bytes_in: int = 0
    flipped: int = 0
    inserted: int = 0
    dropped: int = 0
    _in_burst: bool = False

    def __call__(self, data: bytes) -> bytes:
        out = bytearray()
        rng = self.rng
        # Two states, clean and burst: a burst lasts burst_bytes on average and starts often
        # enough that the stationary corrupted fraction is rate.
        p_end = 1.0 / self.burst_bytes
        p_start = self.rate / (self.burst_bytes * (1.0 - self.rate))
        for byte in data:
            self._in_burst = rng.random() >= p_end if self._in_burst else rng.random() < p_start
            if not self._in_burst:
                out.append(byte)
                continue
            kind = rng.randrange(3)
            if kind == 0:
                out.append(byte ^ (1 << rng.randrange(8)))
                self.flipped += 1
            elif kind == 1:
                out.append(rng.randrange(256))
                out.append(byte)
                self.inserted += 1
            else:
                self.dropped += 1
        self.bytes_in += len(data)
        return bytes(out)

    @property
    def corrupted(self) -> int:
        return self.flipped + self.inserted + self.dropped


@dataclass(slots=True)
class RelayCounters:
    to_host: Corruptor
    to_device: Corruptor
    write_dropped: int = 0


def _counters(rate: float, seed: int, burst_bytes: float) -> RelayCounters:
    return RelayCounters(
        Corruptor(rate, random.Random(seed), burst_bytes), Corruptor(rate, random.Random(seed + 1), burst_bytes)
    )


class PtyRelay:
    """``device`` (a pty path) <-> a new pty whose path is :attr:`endpoint`, corrupting both ways."""

    def __init__(self, device: str, *, rate: float = 0.1, seed: int = 0, burst_bytes: float = 1.0) -> None:
        self._device = device
        self.counters = _counters(rate, seed, burst_bytes)
        self.endpoint: str | None = None
        self._dev_fd: int | None = None
        self._master_fd: int | None = None
        self._slave_fd: int | None = None

    async def start(self) -> str:
        loop = asyncio.get_running_loop()
        self._dev_fd = os.open(self._device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self._dev_fd)
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master_fd, self._slave_fd = master, slave  # the slave stays open: no EIO before the host opens it
        self.endpoint = os.ttyname(slave)
        loop.add_reader(self._dev_fd, self._pump, self._dev_fd, master, self.counters.to_host)
        loop.add_reader(master, self._pump, master, self._dev_fd, self.counters.to_device)
        return self.endpoint

    def _pump(self, src: int, dst: int, corrupt: Corruptor) -> None:
        try:
            data = os.read(src, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno != errno.EIO:  # EIO: the other side of a pty is not open (yet)
                raise
            return
        out = corrupt(data)
        try:
            written = os.write(dst, out)
        except (BlockingIOError, OSError):
            written = 0
        self.counters.write_dropped += len(out) - written

    async def stop(self) -> None:
        loop = asyncio.get_running_loop()
        for fd in (self._dev_fd, self._master_fd):
            if fd is not None:
                loop.remove_reader(fd)
        for fd in (self._dev_fd, self._master_fd, self._slave_fd):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._dev_fd = self._master_fd = self._slave_fd = None


@dataclass(slots=True)
class _Upstream(asyncio.DatagramProtocol):
    relay: UdpRelay

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.relay._from_device(data)


@dataclass(slots=True)
class _Downstream(asyncio.DatagramProtocol):
    relay: UdpRelay

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.relay._from_host(data, addr)


@dataclass(slots=True)
class UdpRelay:
    """The daemon sends to ``127.0.0.1:`` :attr:`port`; the relay forwards to ``device_port`` and back."""

    device_port: int
    rate: float = 0.1
    seed: int = 0
    burst_bytes: float = 1.0
    counters: RelayCounters = field(init=False)
    port: int = 0
    _down: asyncio.DatagramTransport | None = None
    _up: asyncio.DatagramTransport | None = None
    _host_addr: tuple[str, int] | None = None

    def __post_init__(self) -> None:
        self.counters = _counters(self.rate, self.seed, self.burst_bytes)

    async def start(self) -> int:
        loop = asyncio.get_running_loop()
        self._down, _ = await loop.create_datagram_endpoint(lambda: _Downstream(self), local_addr=("127.0.0.1", 0))
        self._up, _ = await loop.create_datagram_endpoint(
            lambda: _Upstream(self), remote_addr=("127.0.0.1", self.device_port)
        )
        self.port = self._down.get_extra_info("sockname")[1]
        return self.port

    def _from_host(self, data: bytes, addr: tuple[str, int]) -> None:
        self._host_addr = addr
        out = self.counters.to_device(data)
        if self._up is not None and out:
            self._up.sendto(out)

    def _from_device(self, data: bytes) -> None:
        out = self.counters.to_host(data)
        if self._down is not None and self._host_addr is not None and out:
            self._down.sendto(out, self._host_addr)

    async def stop(self) -> None:
        for transport in (self._down, self._up):
            if transport is not None:
                transport.close()
        self._down = self._up = None

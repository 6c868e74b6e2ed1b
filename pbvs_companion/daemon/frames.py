"""Frame sources: the one interface the daemon reads images through (a camera in a worker thread,
daemon/sources/, or the simulator's); each frame stamped at the middle of its exposure
(docs/cameras.md, docs/links.md).
"""

from __future__ import annotations

import asyncio
import collections
import sys
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.reconnect import LinkHealth


@dataclass(frozen=True, slots=True)
class Frame:
    """One grayscale image, shape (height, width), uint8; ``t_exposure_ns`` is the middle of its
    exposure, ``t_arrival_ns`` when this process had it, ``decode_ns`` the reader's work on it."""

    seq: int
    t_exposure_ns: int
    t_arrival_ns: int
    gray: NDArray[np.uint8]
    decode_ns: int = 0


class BufferPool:
    """Frame-sized arrays handed out again once nothing but the pool holds them.

    A fresh 1080p frame from glibc under the daemon's fixed mmap threshold is a new mapping, paid
    in page faults on its first touch (about 1.6 ms a gray 1080p frame, docs/performance.md);
    reused, it is not. An array is free when its reference count says that only the pool and the
    caller's argument hold it: a frame still in the queue, in the detector, in a record or
    behind any numpy view of it (a view holds its base) is never handed out. One thread only.
    """

    _FREE_REFS = 3  # the pool's list, the loop variable, getrefcount's argument
    # The count is CPython's up to 3.13; from 3.14 the interpreter may borrow references without
    # counting them, and a held frame could read as free: there the pool hands nothing out.
    _COUNTS_RELIABLE = sys.implementation.name == "cpython" and sys.version_info < (3, 14)

    def __init__(self, size: int = 4) -> None:
        self._arrays: list[NDArray[np.uint8]] = []
        self._size = size

    def take(self, shape: tuple[int, ...]) -> NDArray[np.uint8] | None:
        """A free array of ``shape`` (its contents stale), or None: the caller makes one, then :meth:`keep`."""
        if not self._COUNTS_RELIABLE:
            return None
        for array in self._arrays:
            if array.shape == shape and sys.getrefcount(array) <= self._FREE_REFS:
                return array
        return None

    def keep(self, array: NDArray[np.uint8]) -> None:
        """Pool ``array`` (one the caller made) if there is room, else forget the oldest pooled one."""
        if any(a is array for a in self._arrays):
            return
        if len(self._arrays) >= self._size:
            self._arrays.pop(0)
        self._arrays.append(array)


@dataclass(frozen=True, slots=True)
class FrameSourceHealth(LinkHealth):
    frames: int
    dropped: int
    errors: int
    reopens: int
    last_frame_age_s: float
    stalls: int = 0  # outages longer than camera.stall_timeout_s
    width_px: int = 0
    height_px: int = 0
    timestamp_kind: str = ""  # what the newest frame's stamp was (docs/cameras.md)
    skipped: int = 0  # frames not converted: not the process_every_n-th, or the daemon busy past the next


class FrameSource(Protocol):
    """What the daemon needs of a camera. ``start()`` raises RuntimeError if already started, as
    every link does (reconnect.py); ``stop()`` is idempotent."""

    async def start(self) -> None: ...

    async def stop(self) -> None: ...

    async def next_frame(self) -> Frame:
        """Wait for the newest frame not yet handed out."""
        ...

    def health(self) -> FrameSourceHealth: ...


class FrameQueue:
    """A bounded frame queue that drops the *oldest* frame: a late frame is worth less than a new one."""

    def __init__(self, maxlen: int = 2) -> None:
        self._frames: collections.deque[Frame] = collections.deque(maxlen=maxlen)
        self._event = asyncio.Event()
        self.dropped = 0

    def put(self, frame: Frame) -> None:
        if len(self._frames) == self._frames.maxlen:
            self.dropped += 1
        self._frames.append(frame)
        self._event.set()

    async def get(self) -> Frame:
        while not self._frames:
            self._event.clear()
            await self._event.wait()
        return self._frames.popleft()

    def __len__(self) -> int:
        return len(self._frames)


def __getattr__(name: str):
    # The cv2.VideoCapture source lives with the other sources (daemon/sources/), which build on
    # the types above; imported on first use so that this module stays below them.
    if name == "VideoCaptureSource":
        from pbvs_companion.daemon.sources.opencv import VideoCaptureSource

        return VideoCaptureSource
    raise AttributeError(name)

"""Frame sources: the one interface the daemon reads images through (a camera in a worker thread,
or the simulator's); each frame stamped at exposure (docs/deploy.md, docs/links.md).
"""

from __future__ import annotations

import asyncio
import collections
import logging
import threading
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from pbvs_companion import clock
from pbvs_companion.reconnect import Backoff, LinkHealth, LinkState, ReconnectLogic

_LOGGER = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Frame:
    """One grayscale image, shape (height, width), uint8."""

    seq: int
    t_exposure_ns: int
    t_arrival_ns: int
    gray: NDArray[np.uint8]


_BACKOFF_MIN_S = 0.1


@dataclass(frozen=True, slots=True)
class FrameSourceHealth(LinkHealth):
    frames: int
    dropped: int
    errors: int
    reopens: int
    last_frame_age_s: float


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


class VideoCaptureSource:
    """``cv2.VideoCapture`` in a worker thread, reopened with capped backoff when it fails."""

    def __init__(
        self,
        source: str,
        *,
        latency_ms: float,
        timestamp_source: Literal["arrival", "driver"] = "arrival",
        queue_length: int = 2,
        read_timeout_s: float = 2.0,
        backoff_max_s: float = 5.0,
        width_px: int | None = None,
        height_px: int | None = None,
    ) -> None:
        self._source = source
        self._latency_ns = int(latency_ms * 1e6)
        self._timestamp_source = timestamp_source
        self._queue_length = queue_length
        self._read_timeout_s = read_timeout_s
        self._link = ReconnectLogic(
            f"camera {source!r}", _LOGGER, Backoff(min(_BACKOFF_MIN_S, backoff_max_s), backoff_max_s)
        )
        self._size = (width_px, height_px)
        self._queue: FrameQueue | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._frames = 0
        self._errors = 0
        self._reopens = 0
        self._last_frame_ns: int | None = None

    async def start(self) -> None:
        self._link.claim_start()
        self._loop = asyncio.get_running_loop()
        self._queue = FrameQueue(self._queue_length)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"camera:{self._source}", daemon=True)
        self._thread.start()

    async def stop(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            # A driver stuck in read() cannot be interrupted; the thread is a daemon thread and
            # is abandoned after the timeout rather than holding up shutdown.
            await asyncio.get_running_loop().run_in_executor(None, thread.join, self._read_timeout_s)
        await self._link.stop()

    async def next_frame(self) -> Frame:
        assert self._queue is not None, "start() first"
        return await self._queue.get()

    def health(self) -> FrameSourceHealth:
        age = (clock.monotonic_ns() - self._last_frame_ns) * 1e-9 if self._last_frame_ns is not None else float("inf")
        return FrameSourceHealth(
            **self._link.link_fields(),
            frames=self._frames,
            dropped=self._queue.dropped if self._queue is not None else 0,
            errors=self._errors,
            reopens=self._reopens,
            last_frame_age_s=age,
        )

    # --- worker thread ----------------------------------------------------------------------------

    def _open(self):
        import cv2

        source: int | str = int(self._source) if self._source.isdigit() else self._source
        capture = cv2.VideoCapture(source)
        if capture.isOpened():
            width, height = self._size
            if width:
                capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            if height:
                capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        return capture

    def _run(self) -> None:
        seq = 0
        while not self._stop.is_set():
            self._link.set_state(LinkState.CONNECTING)
            capture = self._open()
            if capture.isOpened():
                try:
                    seq = self._stream(capture, seq)
                finally:
                    capture.release()
                if self._stop.is_set():
                    break
                self._link.note_error("stopped delivering")
                delay_s = self._link.session_ended()
            else:
                self._errors += 1
                self._link.note_error("did not open")
                delay_s = self._link.failed_attempt()
            self._stop.wait(delay_s)
            self._reopens += 1

    def _stream(self, capture, seq: int) -> int:
        """Read frames until a read fails or the source is stopped; the next sequence number."""
        import cv2

        while not self._stop.is_set():
            ok, image = capture.read()
            arrival_ns = clock.monotonic_ns()
            if not ok or image is None:
                self._errors += 1
                break
            self._link.set_state(LinkState.UP)
            capture_ns = arrival_ns
            if self._timestamp_source == "driver":
                driver_ms = capture.get(cv2.CAP_PROP_POS_MSEC)
                if driver_ms > 0.0:
                    capture_ns = int(driver_ms * 1e6)
            gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            frame = Frame(seq, capture_ns - self._latency_ns, arrival_ns, gray)
            seq += 1
            self._frames += 1
            self._last_frame_ns = arrival_ns
            self._deliver(frame)
        return seq

    def _deliver(self, frame: Frame) -> None:
        loop, queue = self._loop, self._queue
        if loop is None or queue is None:
            return
        try:
            loop.call_soon_threadsafe(queue.put, frame)
        except RuntimeError:  # the loop closed under us during shutdown
            self._stop.set()

"""Frame sources: the one interface the daemon reads images through.

A real camera is ``cv2.VideoCapture`` (a V4L2 index or device, a GStreamer pipeline, an RTSP URL
or a file) running in a worker thread, so a hung driver never blocks the event loop. The
simulator's camera implements the same :class:`FrameSource` protocol.

Each frame is stamped at exposure: ``t_exposure_ns = t_capture_ns - latency``. The capture time
is the frame's arrival in this process, or with ``timestamp_source="driver"`` the driver's
buffer timestamp (V4L2 stamps buffers on CLOCK_MONOTONIC, which OpenCV reports as
CAP_PROP_POS_MSEC) so that delivery jitter does not become attitude error.
"""

from __future__ import annotations

import asyncio
import collections
import enum
import logging
import threading
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from pbvs_companion import clock

_LOGGER = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Frame:
    """One grayscale image, shape (height, width), uint8."""

    seq: int
    t_exposure_ns: int
    t_arrival_ns: int
    gray: NDArray[np.uint8]


class SourceState(enum.Enum):
    STOPPED = "stopped"
    OPENING = "opening"
    STREAMING = "streaming"
    FAILED = "failed"


@dataclass(frozen=True, slots=True)
class FrameSourceHealth:
    state: SourceState
    frames: int
    dropped: int
    errors: int
    reopens: int
    last_frame_age_s: float


class FrameSource(Protocol):
    """What the daemon needs of a camera."""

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
        self._backoff_max_s = backoff_max_s
        self._size = (width_px, height_px)
        self._queue: FrameQueue | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._state = SourceState.STOPPED
        self._frames = 0
        self._errors = 0
        self._reopens = 0
        self._last_frame_ns: int | None = None

    async def start(self) -> None:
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
        self._state = SourceState.STOPPED

    async def next_frame(self) -> Frame:
        assert self._queue is not None, "start() first"
        return await self._queue.get()

    def health(self) -> FrameSourceHealth:
        age = (clock.monotonic_ns() - self._last_frame_ns) * 1e-9 if self._last_frame_ns is not None else float("inf")
        return FrameSourceHealth(
            state=self._state,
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
        import cv2

        backoff_s = 0.1
        seq = 0
        while not self._stop.is_set():
            self._state = SourceState.OPENING
            capture = self._open()
            if not capture.isOpened():
                self._errors += 1
                self._state = SourceState.FAILED
                _LOGGER.warning("camera %r did not open; retrying in %.1f s", self._source, backoff_s)
                self._stop.wait(backoff_s)
                backoff_s = min(self._backoff_max_s, backoff_s * 2.0)
                self._reopens += 1
                continue
            try:
                while not self._stop.is_set():
                    ok, image = capture.read()
                    arrival_ns = clock.monotonic_ns()
                    if not ok or image is None:
                        self._errors += 1
                        break
                    backoff_s = 0.1
                    self._state = SourceState.STREAMING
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
            finally:
                capture.release()
            if not self._stop.is_set():
                self._state = SourceState.FAILED
                _LOGGER.warning("camera %r stopped delivering; reopening in %.1f s", self._source, backoff_s)
                self._stop.wait(backoff_s)
                backoff_s = min(self._backoff_max_s, backoff_s * 2.0)
                self._reopens += 1

    def _deliver(self, frame: Frame) -> None:
        loop, queue = self._loop, self._queue
        if loop is None or queue is None:
            return
        try:
            loop.call_soon_threadsafe(queue.put, frame)
        except RuntimeError:  # the loop closed under us during shutdown
            self._stop.set()

"""The shell every camera runs in: a reader in a worker thread, a one-frame slot that always hands
the newest frame, a stall watchdog, and reopening with backoff under ``ReconnectLogic``.

A *reader* is what a kind of source opens (a V4L2 device, an RTSP stream, a Pi camera, a file):
it reads one frame at a time and says what its timestamp means (docs/cameras.md).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from pbvs_companion import clock
from pbvs_companion.daemon import priority, stages
from pbvs_companion.daemon.frames import BufferPool, Frame, FrameQueue, FrameSourceHealth
from pbvs_companion.reconnect import Backoff, LinkState, ReconnectLogic

_LOGGER = logging.getLogger("pbvs_companion.daemon.frames")

TimestampKind = Literal["arrival", "driver", "sensor", "stream", "file"]
BACKOFF_MIN_S = 0.1
# Frames flow again within this plus an open after the camera returns, however long it was gone.
BACKOFF_MAX_S = 2.0
# The watchdog looks at the newest frame's age this often (at most; a quarter of the stall timeout).
_WATCHDOG_PERIOD_S = 0.05
_KIND_WINDOW = 64
# The daemon's recent busy times (taking a frame to asking for the next) and the source's frame
# intervals: a frame the daemon will not be ready for before the next one arrives is skipped.
_BUSY_WINDOW = 15


class SourceError(Exception):
    """A source that cannot be opened or read, with the one-line reason an operator acts on."""


class StreamBehindError(SourceError):
    """The reader has fallen behind the stream (a backlog in the socket, the decoder too slow):
    counted as a stall, and the stream is opened again to start from its newest frame."""


# The window over which a stream's least delay is taken: 10 s at 30 fps (a sender's clock 100 ppm
# off drifts 1 ms over it).
_STREAM_CLOCK_WINDOW = 300
_STREAM_CLOCK_RESTART_NS = 500_000_000


class StreamClock:
    """A stream's presentation times (the sender's clock) mapped onto the host clock by the least
    delay seen over a window, as a clock sync takes the fastest exchange: a frame that waited in a
    socket or behind a slow decoder keeps the time it was sent, not the time it was read."""

    def __init__(self, window: int = _STREAM_CLOCK_WINDOW) -> None:
        self._offsets: collections.deque[int] = collections.deque(maxlen=window)
        self._last_pts_ns: int | None = None

    def map(self, pts_ns: int, arrival_ns: int) -> tuple[int, int]:
        """(the frame's time on the host clock, how far behind the stream its arrival was)."""
        if self._last_pts_ns is not None and pts_ns < self._last_pts_ns - _STREAM_CLOCK_RESTART_NS:
            # The sender restarted its clock (a new session, a loop). A repeated or slightly earlier
            # time is not a restart: clearing on it would forget the lag it must measure.
            self._offsets.clear()
        self._last_pts_ns = pts_ns
        offset = arrival_ns - pts_ns
        self._offsets.append(offset)
        least = min(self._offsets)
        return pts_ns + least, offset - least


@dataclass(frozen=True, slots=True)
class RawFrame:
    """What a reader hands the shell. ``stamp_ns`` is on the host monotonic clock and means what
    ``kind`` says: arrival in this process, the driver's buffer time, the sensor's end of
    exposure (of the first row), a stream's presentation time mapped by its least delay
    (:class:`StreamClock`), or a file's presentation time placed on the host clock."""

    image: NDArray[np.uint8]
    stamp_ns: int
    kind: TimestampKind
    arrival_ns: int
    exposure_ns: int | None = None  # the frame's own exposure time, where the source reports it
    decode_ns: int = 0
    # This thread's CPU for the frame: its decode (grab), its conversion (retrieve) (docs/performance.md).
    decode_cpu_ns: int = 0
    convert_cpu_ns: int = 0


class Reader(Protocol):
    def read(self, stop: threading.Event) -> RawFrame | None:
        """The next frame; None when the stream ended or failed (the shell reopens it)."""
        ...

    def close(self) -> None: ...

    # Optional: ``skip(stop)`` takes the next frame off the source without decoding or converting
    # more of it than the source must (a grab without its retrieve); False when the stream ended.


def exposure_mid_ns(frame: RawFrame, latency_ns: int, exposure_ns: int) -> int:
    """The middle of the frame's exposure on the host clock.

    A sensor stamp is the end of the exposure: half the exposure (the frame's own, else the
    configured one) back, then the configured residual ``latency_ns``. Every other stamp is
    later than the exposure's middle by ``latency_ns`` (``camera.latency_ms``).
    """
    if frame.kind == "sensor":
        own = frame.exposure_ns if frame.exposure_ns is not None else exposure_ns
        return frame.stamp_ns - own // 2 - latency_ns
    return frame.stamp_ns - latency_ns


def gray(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    import cv2

    if image.ndim == 2:
        return image
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def average_down(
    image: NDArray[np.uint8], size: tuple[int, int], buffers: BufferPool | None = None
) -> NDArray[np.uint8]:
    """``image`` at ``size`` (width, height) where it is a whole multiple of it (the degrade
    ladder's 960x540 from a 1920x1080 camera), averaged over each block; else as it is."""
    width, height = size
    factor = image.shape[1] // width
    if factor < 2 or image.shape[1] != width * factor or image.shape[0] != height * factor:
        return image
    import cv2

    out = buffers.take((height, width)) if buffers is not None else None
    out = cv2.resize(image, (width, height), dst=out, interpolation=cv2.INTER_AREA)
    if buffers is not None:
        buffers.keep(out)
    return out


def _most_common(kinds: list[TimestampKind]) -> str:
    if not kinds:
        return ""
    if kinds.count(kinds[0]) == len(kinds):
        return kinds[0]  # a source's one kind, without a Counter at every servo tick's health()
    return collections.Counter(kinds).most_common(1)[0][0]


class CaptureSource:
    """A :class:`~pbvs_companion.daemon.frames.FrameSource` around ``opener`` (which returns a
    :class:`Reader` or raises :class:`SourceError`), run in a worker thread so an open or a read
    that blocks never holds up the event loop.

    ``queue_length`` 1 is the newest-frame slot (an older frame not yet taken is dropped and
    counted). ``lossless`` holds the reader until the daemon has taken each frame (a file played
    as fast as possible). ``expected_size`` (width, height) refuses frames of another size.
    """

    def __init__(
        self,
        name: str,
        opener: Callable[[], Reader],
        *,
        latency_ms: float,
        exposure_ms: float = 0.0,
        arrival_stamps: bool = False,
        stall_timeout_s: float = 1.0,
        queue_length: int = 1,
        lossless: bool = False,
        expected_size: tuple[int, int] | None = None,
        backoff_max_s: float = BACKOFF_MAX_S,
        join_timeout_s: float = 2.0,
        every_n: int = 1,
    ) -> None:
        self.name = name
        self._opener = opener
        self._latency_ns = round(latency_ms * 1e6)
        self._exposure_ns = round(exposure_ms * 1e6)
        self._arrival_stamps = arrival_stamps
        self._stall_ns = round(stall_timeout_s * 1e9)
        self._queue_length = queue_length
        self._lossless = lossless
        self._expected_size = expected_size
        self._small_buffers = BufferPool()  # the 960x540 rung's averaged frames (camera thread)
        self._join_timeout_s = join_timeout_s
        self._link = ReconnectLogic(
            f"camera {name!r}", _LOGGER, Backoff(min(BACKOFF_MIN_S, backoff_max_s), backoff_max_s)
        )
        self._queue: FrameQueue | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._watchdog: asyncio.Task[None] | None = None
        self._stop = threading.Event()
        self._taken = threading.Event()
        self._generation = 0
        self._lock = threading.Lock()
        self._frames = 0
        self._errors = 0
        self._reopens = 0
        self._stalls = 0
        self._stall_counted = True  # nothing to stall before the first frame
        self._last_frame_ns: int | None = None
        self._reading_since_ns: int | None = None
        self._size: tuple[int, int] | None = None
        # The stamp kinds of the newest frames: a source whose stamp fails now and then (a
        # repeated presentation time, timed at arrival instead) is still reported by its kind.
        self._kinds: collections.deque[TimestampKind] = collections.deque(maxlen=_KIND_WINDOW)
        # Frames the daemon would never take (docs/performance.md): every ``every_n``-th frame is
        # taken (camera.process_every_n), and one arriving while the daemon is busy past the next
        # frame's arrival is skipped before its conversion (its retrieve) rather than dropped after.
        self._every_n = every_n
        self._grabbed = 0
        self._skipped = 0
        self._last_grab_ns: int | None = None
        self._intervals: collections.deque[int] = collections.deque(maxlen=_BUSY_WINDOW)
        self._busy: collections.deque[int] = collections.deque(maxlen=_BUSY_WINDOW)
        self._busy_since_ns: int | None = None

    # --- the FrameSource interface ----------------------------------------------------------------

    async def start(self) -> None:
        self._link.claim_start()
        self._loop = asyncio.get_running_loop()
        self._queue = FrameQueue(self._queue_length)
        self._stop.clear()
        self._taken.set()
        self._spawn_worker()
        self._watchdog = asyncio.create_task(self._watch(), name=f"camera-watchdog:{self.name}")

    async def stop(self) -> None:
        self._stop.set()
        self._taken.set()
        watchdog, self._watchdog = self._watchdog, None
        if watchdog is not None:
            watchdog.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await watchdog
        thread, self._thread = self._thread, None
        if thread is not None:
            # A driver stuck in read() cannot be interrupted; the thread is a daemon thread and
            # is abandoned after the timeout rather than holding up shutdown.
            await asyncio.get_running_loop().run_in_executor(None, thread.join, self._join_timeout_s)
        await self._link.stop()

    async def next_frame(self) -> Frame:
        assert self._queue is not None, "start() first"
        if self._busy_since_ns is not None:
            self._busy.append(clock.monotonic_ns() - self._busy_since_ns)
            self._busy_since_ns = None
        frame = await self._queue.get()
        self._taken.set()
        self._busy_since_ns = clock.monotonic_ns()
        return frame

    def health(self) -> FrameSourceHealth:
        now = clock.monotonic_ns()
        age = (now - self._last_frame_ns) * 1e-9 if self._last_frame_ns is not None else float("inf")
        width, height = self._size or (0, 0)
        return FrameSourceHealth(
            **self._link.link_fields(),
            frames=self._frames,
            dropped=self._queue.dropped if self._queue is not None else 0,
            errors=self._errors,
            reopens=self._reopens,
            last_frame_age_s=age,
            stalls=self._stalls,
            skipped=self._skipped,
            width_px=width,
            height_px=height,
            timestamp_kind=_most_common(list(self._kinds)),  # a copy: the worker appends meanwhile
        )

    # --- the watchdog (event loop) ----------------------------------------------------------------

    async def _watch(self) -> None:
        period_s = min(_WATCHDOG_PERIOD_S, self._stall_ns * 0.25e-9)
        while True:
            await asyncio.sleep(period_s)
            self._check_stall(clock.monotonic_ns())

    def _check_stall(self, now_ns: int) -> None:
        """Count an outage once when the newest frame gets older than the stall timeout; a reader
        blocked in read() that long is abandoned and the source opened again in a new thread."""
        last = self._last_frame_ns
        if last is None or now_ns - last <= self._stall_ns:
            return
        if not self._stall_counted:
            self._stall_counted = True
            self._stalls += 1
            self._link.note_error(f"no frame for {self._stall_ns / 1e9:g} s")
            if self._link.state is LinkState.UP:
                self._link.set_state(LinkState.STALE)
        reading = self._reading_since_ns
        if reading is not None and now_ns - reading > self._stall_ns:
            self._reading_since_ns = None
            self._reopens += 1
            self._spawn_worker()  # the old thread exits when its read returns

    # --- frames the daemon would not take (the worker thread) -------------------------------------

    def wanted(self, grabbed_ns: int) -> bool:
        """Whether the frame a reader has just grabbed is worth its conversion (False: skip it)."""
        last, self._last_grab_ns = self._last_grab_ns, grabbed_ns
        if last is not None:
            self._intervals.append(grabbed_ns - last)
        self._grabbed += 1
        if self._every_n > 1 and self._grabbed % self._every_n:
            self._skipped += 1
            return False
        busy_since = self._busy_since_ns
        if self._lossless or busy_since is None or len(self._busy) < 5 or len(self._intervals) < 5:
            return True
        # The daemon still busy when the next frame it would take arrives: this one would be dropped.
        free_ns = busy_since + sorted(self._busy)[len(self._busy) // 2]
        next_ns = grabbed_ns + sorted(self._intervals)[len(self._intervals) // 2] * self._every_n
        if free_ns > next_ns:
            self._skipped += 1
            return False
        return True

    # --- the worker thread ------------------------------------------------------------------------

    def _spawn_worker(self) -> None:
        with self._lock:
            self._generation += 1
            generation = self._generation
        self._thread = threading.Thread(target=self._run, args=(generation,), name=f"camera:{self.name}", daemon=True)
        self._thread.start()

    def _current(self, generation: int) -> bool:
        return generation == self._generation and not self._stop.is_set()

    def _run(self, generation: int) -> None:
        priority.lower_this_thread()  # before the reader opens: FFmpeg's decoder threads inherit it
        if stages.PROFILE is not None:
            stages.PROFILE.note_thread()
        first = True
        while self._current(generation):
            if not first:
                self._reopens += 1
            first = False
            self._link.set_state(LinkState.CONNECTING)
            try:
                reader = self._opener()
            except SourceError as exc:
                self._errors += 1
                self._link.note_error(str(exc))
                self._stop.wait(self._link.failed_attempt())
                continue
            if hasattr(reader, "wanted"):
                reader.wanted = self.wanted  # type: ignore[attr-defined]
            self._last_grab_ns = None
            try:
                problem = self._stream(reader, generation)
            finally:
                reader.close()
            if not self._current(generation):
                break
            self._link.note_error(problem)
            self._stop.wait(self._link.session_ended())

    def _stream(self, reader: Reader, generation: int) -> str:
        """Read frames until the reader fails or this worker is replaced; why it ended."""
        while self._current(generation):
            self._reading_since_ns = clock.monotonic_ns()
            try:
                raw = reader.read(self._stop)
            except StreamBehindError as exc:
                self._stalls += 1
                raw, problem = None, str(exc)
            except SourceError as exc:
                raw, problem = None, str(exc)
            else:
                problem = "stopped delivering"
            self._reading_since_ns = None
            if not self._current(generation):
                return "replaced"
            if raw is None:
                self._errors += 1
                return problem
            t0_cpu = stages.thread_cpu_ns()
            image = self._working_image(gray(raw.image))
            size = (image.shape[1], image.shape[0])
            self._size = size
            if stages.PROFILE is not None:
                stages.PROFILE.frame("decode", self._frames, raw.decode_cpu_ns)
                stages.PROFILE.frame("colour", self._frames, raw.convert_cpu_ns + stages.thread_cpu_ns() - t0_cpu)
            if self._expected_size is not None and size != self._expected_size:
                self._errors += 1
                return (
                    f"delivers {size[0]}x{size[1]} frames, camera.width_px x height_px is "
                    f"{self._expected_size[0]}x{self._expected_size[1]}"
                )
            self._hand_over(raw, image)
        return "stopped"

    def _working_image(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        if self._expected_size is None:
            return image
        return average_down(image, self._expected_size, self._small_buffers)

    def _hand_over(self, raw: RawFrame, image: NDArray[np.uint8]) -> None:
        self._link.set_state(LinkState.UP)
        if self._arrival_stamps:
            raw = RawFrame(raw.image, raw.arrival_ns, "arrival", raw.arrival_ns, raw.exposure_ns, raw.decode_ns)
        self._kinds.append(raw.kind)
        frame = Frame(
            self._frames,
            exposure_mid_ns(raw, self._latency_ns, self._exposure_ns),
            raw.arrival_ns,
            image,
            decode_ns=raw.decode_ns,
        )
        if self._lossless:
            while not self._taken.wait(0.1):
                if self._stop.is_set():
                    return
            self._taken.clear()
        self._frames += 1
        self._last_frame_ns = raw.arrival_ns
        self._stall_counted = False
        loop, queue = self._loop, self._queue
        if loop is None or queue is None:
            return
        try:
            loop.call_soon_threadsafe(queue.put, frame)
        except RuntimeError:  # the loop closed under us during shutdown
            self._stop.set()

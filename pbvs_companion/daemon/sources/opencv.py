"""The readers behind ``cv2.VideoCapture``: V4L2 devices, RTSP/HTTP streams through FFmpeg with
low-latency options, GStreamer pipelines (where this OpenCV has GStreamer) and video files."""

from __future__ import annotations

import functools
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from pbvs_companion import clock
from pbvs_companion.daemon import stages
from pbvs_companion.daemon.frames import BufferPool
from pbvs_companion.daemon.sources.base import (
    CaptureSource,
    RawFrame,
    SourceError,
    StreamBehindError,
    StreamClock,
    TimestampKind,
)

# OpenCV's FFmpeg backend reads its options from this variable at each open ("key;value|...").
_FFMPEG_OPTIONS_ENV = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
_ENV_LOCK = threading.Lock()
# No demuxer buffering, no reordering wait, no probing beyond what the SDP says: a frame is
# handed over as soon as it is decoded (OpenCV's defaults buffer about a second).
_LOW_LATENCY_OPTIONS = ("fflags", "nobuffer"), ("flags", "low_delay"), ("max_delay", "0"), ("reorder_queue_size", "0")
OPEN_TIMEOUT_S = 5.0
# A V4L2 driver stamp further than this from the frame's arrival is not on this host's clock.
_DRIVER_STAMP_MAX_AGE_NS = 1_000_000_000
VIDEO_FILE_MAX_BYTES = 1 << 40
# A presentation time this far back is a sender that restarted its clock (StreamClock starts over).
_PTS_RESTART_NS = 500_000_000


@functools.cache
def gstreamer_available() -> bool:
    """Whether this OpenCV was built with GStreamer (the PyPI wheels are not)."""
    import cv2

    for line in cv2.getBuildInformation().splitlines():
        if line.strip().startswith("GStreamer:"):
            return line.split(":", 1)[1].strip().upper().startswith("YES")
    return False


GSTREAMER_MISSING = (
    "this OpenCV has no GStreamer (cv2.getBuildInformation(): GStreamer: NO, as the PyPI wheels): "
    "use the rtsp:// URL or /dev/videoN directly, or install an OpenCV built with GStreamer"
)


# The stream's parameters come from the RTSP SDP (sprop-parameter-sets) without probing: the
# first frame 0.2 s after the open instead of 1.1 s (docs/cameras.md). A stream that needs probing
# (parameters only in-band) is opened again with FFmpeg's default probe.
_QUICK_PROBE = ("analyzeduration", "0"), ("probesize", "32")


def ffmpeg_options(transport: Literal["tcp", "udp"] | None, *, quick_probe: bool = True) -> str:
    """The OPENCV_FFMPEG_CAPTURE_OPTIONS value for a low-latency stream."""
    pairs = ([("rtsp_transport", transport)] if transport else []) + list(_LOW_LATENCY_OPTIONS)
    if quick_probe:
        pairs += _QUICK_PROBE
    return "|".join(f"{key};{value}" for key, value in pairs)


class CvReader:
    """One open ``cv2.VideoCapture``; ``stamp`` says how a frame is timed."""

    def __init__(
        self, capture: Any, kind: TimestampKind, *, end: str = "stopped delivering", behind_s: float | None = None
    ) -> None:
        self._capture = capture
        self._kind = kind  # "file": paced at the file's presentation times; "stream": mapped by StreamClock
        self._end = end
        self._clock = StreamClock() if kind == "stream" else None
        self._last_pts_ns: int | None = None
        self._behind_ns = round(behind_s * 1e9) if behind_s is not None else None
        self._t0_ns: int | None = None
        self._pos0_ms = 0.0
        # Set by the shell: whether a grabbed frame is worth its retrieve (base.CaptureSource.wanted).
        self.wanted: Callable[[int], bool] | None = None
        self._first = True
        self._buffers = BufferPool()
        self._shape: tuple[int, ...] | None = None

    def read(self, stop: threading.Event) -> RawFrame | None:
        import cv2

        while True:
            t0_cpu = stages.thread_cpu_ns()
            if not self._capture.grab():  # waits for the stream, then decodes
                raise SourceError(self._end)
            grabbed_ns = clock.monotonic_ns()
            decode_cpu_ns = stages.thread_cpu_ns() - t0_cpu
            if self.wanted is None or self.wanted(grabbed_ns):
                break
            # Skipped: never retrieved (for V4L2 MJPEG, never decoded), only kept to the file's pace.
            if stages.PROFILE is not None:
                stages.PROFILE.frame("skipped", -1, decode_cpu_ns)
            if self._kind == "file":
                self._paced_stamp(cv2, stop, grabbed_ns)
            if stop.is_set():
                return None
        t1_cpu = stages.thread_cpu_ns()
        ok, image = self._retrieve(cv2)
        decode_ns = clock.monotonic_ns() - grabbed_ns
        convert_cpu_ns = stages.thread_cpu_ns() - t1_cpu
        if not ok or image is None:
            raise SourceError(self._end)
        stamp_ns, kind, arrival_ns = grabbed_ns, self._kind, grabbed_ns
        if kind == "driver":
            stamp_ns, kind = self._driver_stamp(cv2, grabbed_ns)
        elif kind == "stream":
            stamp_ns, kind = self._stream_stamp(cv2, grabbed_ns)
        elif kind == "file":
            stamp_ns = self._paced_stamp(cv2, stop, grabbed_ns)
            arrival_ns = clock.monotonic_ns()  # handed over at its time, not before
        return RawFrame(
            image,
            stamp_ns,
            kind,
            arrival_ns,
            decode_ns=decode_ns,
            decode_cpu_ns=decode_cpu_ns,
            convert_cpu_ns=convert_cpu_ns,
        )

    def _retrieve(self, cv2: Any) -> tuple[bool, Any]:
        if not self._first:
            # Into a pooled array of the last frame's shape where one is free (OpenCV writes into
            # an output of the right size and type, else it makes a new one, which is kept).
            buffer = self._buffers.take(self._shape) if self._shape is not None else None
            ok, image = self._capture.retrieve() if buffer is None else self._capture.retrieve(buffer)
            if ok and image is not None:
                self._shape = image.shape
                self._buffers.keep(image)
            return ok, image
        # The first luma-plane frame warns once per process that its format "will be treated as 8UC1".
        self._first = False
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        try:
            return self._capture.retrieve()
        finally:
            cv2.utils.logging.setLogLevel(level)

    def _driver_stamp(self, cv2: Any, arrival_ns: int) -> tuple[int, TimestampKind]:
        # OpenCV's V4L2 backend gives the buffer's timestamp (CLOCK_MONOTONIC on every current
        # driver) in ms; a driver on another clock is caught and timed at arrival instead.
        driver_ns = round(self._capture.get(cv2.CAP_PROP_POS_MSEC) * 1e6)
        if 0 < arrival_ns - driver_ns <= _DRIVER_STAMP_MAX_AGE_NS:
            return driver_ns, "driver"
        return arrival_ns, "arrival"

    def _stream_stamp(self, cv2: Any, arrival_ns: int) -> tuple[int, TimestampKind]:
        pts_ns = round(float(self._capture.get(cv2.CAP_PROP_POS_MSEC)) * 1e6)
        last, self._last_pts_ns = self._last_pts_ns, pts_ns
        if self._clock is None or pts_ns < 0 or (last is not None and 0 <= last - pts_ns <= _PTS_RESTART_NS):
            # No presentation time, or one that did not advance (a stream without them, MJPEG over
            # HTTP; now and then OpenCV repeats one): the arrival it is, for this frame.
            return arrival_ns, "arrival"
        stamp_ns, behind_ns = self._clock.map(pts_ns, arrival_ns)
        if self._behind_ns is not None and behind_ns > self._behind_ns:
            raise StreamBehindError(f"frames {behind_ns / 1e9:.1f} s behind the stream (reader too slow)")
        return stamp_ns, "stream"

    def _paced_stamp(self, cv2: Any, stop: threading.Event, arrival_ns: int) -> int:
        """The frame's presentation time placed on the host clock, once that time has come."""
        pos_ms = float(self._capture.get(cv2.CAP_PROP_POS_MSEC))
        if self._t0_ns is None:
            self._t0_ns, self._pos0_ms = arrival_ns, pos_ms
        due_ns = self._t0_ns + round((pos_ms - self._pos0_ms) * 1e6)
        wait_s = (due_ns - clock.monotonic_ns()) * 1e-9
        if wait_s > 0.0:
            stop.wait(wait_s)
        return due_ns

    def close(self) -> None:
        self._capture.release()


def _video_capture(target: int | str, api: int, params: list[int] | None = None) -> Any:
    import cv2

    return cv2.VideoCapture(target, api, params or [])


# Pixel formats (FFmpeg's codec tags) whose first plane is the luma or the gray image: with its BGR
# conversion off, OpenCV's FFmpeg backend hands that plane over as one 8-bit channel, which is the
# gray frame without a conversion (docs/performance.md). Other formats are converted to BGR as before.
_LUMA_FIRST_FORMATS = frozenset(
    {"I420", "IYUV", "YV12", "NV12", "NV21", "J420", "Y42B", "422P", "J422", "444P", "J444", "440P", "411P", "Y41B"}
    | {"Y800", "GREY", "Y8  ", "GRAY"}
)


def _fourcc(value: float) -> str:
    code = int(value)
    return "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))


def ffmpeg_capture(target: str, params: list[int] | None = None) -> Any:
    """``cv2.VideoCapture(target, CAP_FFMPEG)`` delivering the luma plane where the stream's pixel
    format has it first (no BGR round trip), else BGR frames."""
    import cv2

    params = list(params or [])
    level = cv2.utils.logging.getLogLevel()
    # The backend warns on every open that the raw format is "at your own risk": checked just below.
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        capture = _video_capture(target, cv2.CAP_FFMPEG, [*params, cv2.CAP_PROP_CONVERT_RGB, 0])
    finally:
        cv2.utils.logging.setLogLevel(level)
    if not capture.isOpened() or _fourcc(capture.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT)) in _LUMA_FIRST_FORMATS:
        return capture
    capture.release()
    return _video_capture(target, cv2.CAP_FFMPEG, params)


def open_v4l2(
    target: str, index: int | None, size: tuple[int, int] | None, fps: float | None, *, driver: bool
) -> CvReader:
    import cv2

    if index is None and not os.path.exists(target):
        raise SourceError(f"{target}: no such device")
    capture = _video_capture(index if index is not None else target, cv2.CAP_V4L2)
    if not capture.isOpened():
        capture.release()
        raise SourceError(f"{target}: the V4L2 device did not open (busy, or not a capture device)")
    if size is not None:
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, size[0])
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, size[1])
    if fps:
        capture.set(cv2.CAP_PROP_FPS, fps)
    capture.set(cv2.CAP_PROP_BUFFERSIZE, 2)  # the driver's queue: the newest frame, not a second ago's
    return CvReader(capture, "driver" if driver else "arrival")


def open_stream(url: str, transport: Literal["tcp", "udp"] | None, read_timeout_s: float) -> CvReader:
    """An RTSP or HTTP stream through OpenCV's FFmpeg backend with low-latency options."""
    import cv2

    params = [
        cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
        round(OPEN_TIMEOUT_S * 1000),
        cv2.CAP_PROP_READ_TIMEOUT_MSEC,
        max(100, round(read_timeout_s * 1000)),
    ]
    for quick_probe in (True, False):
        with _ENV_LOCK:
            previous = os.environ.get(_FFMPEG_OPTIONS_ENV)
            os.environ[_FFMPEG_OPTIONS_ENV] = ffmpeg_options(transport, quick_probe=quick_probe)
            t0_ns = clock.monotonic_ns()
            try:
                capture = ffmpeg_capture(url, params)
            finally:
                if previous is None:
                    os.environ.pop(_FFMPEG_OPTIONS_ENV, None)
                else:
                    os.environ[_FFMPEG_OPTIONS_ENV] = previous
        if capture.isOpened() and capture.get(cv2.CAP_PROP_FRAME_WIDTH) > 0:
            end = f"no frame for {read_timeout_s:g} s, or the stream closed"
            return CvReader(capture, "stream", end=end, behind_s=read_timeout_s)
        capture.release()
        if clock.monotonic_ns() - t0_ns >= OPEN_TIMEOUT_S * 1e9:
            break  # unreachable: no second wait
    raise SourceError(f"{redact(url)} did not open (refused, unreachable or no video within {OPEN_TIMEOUT_S:g} s)")


def redact(url: str) -> str:
    """The URL without a password (a camera's rtsp://user:pass@host/...)."""
    from urllib.parse import urlsplit, urlunsplit

    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = f"{parts.username}:***@{parts.hostname}" + (f":{parts.port}" if parts.port else "")
    return urlunsplit(parts._replace(netloc=netloc))


def open_gstreamer(pipeline: str) -> CvReader:
    import cv2

    if not gstreamer_available():
        raise SourceError(GSTREAMER_MISSING)
    capture = _video_capture(pipeline, cv2.CAP_GSTREAMER)
    if not capture.isOpened():
        capture.release()
        raise SourceError("the GStreamer pipeline did not start")
    return CvReader(capture, "arrival")


def file_problem(path: str) -> str | None:
    """Why ``path`` cannot be a video file (None if it is a regular file we can read)."""
    from pbvs_companion.files import FileError, check_input_file

    try:
        check_input_file(Path(path), VIDEO_FILE_MAX_BYTES)
    except FileError as exc:
        return str(exc)
    return None


def open_file(path: str, *, pace: bool) -> CvReader:
    import cv2

    problem = file_problem(path)
    if problem is not None:
        raise SourceError(problem)
    capture = ffmpeg_capture(path)
    if not capture.isOpened() or capture.get(cv2.CAP_PROP_FRAME_WIDTH) <= 0:
        capture.release()
        raise SourceError(f"{path}: not a video file OpenCV can read")
    return CvReader(capture, "file" if pace else "arrival", end="end of the file: playing it again")


class VideoCaptureSource(CaptureSource):
    """``cv2.VideoCapture(source)`` as it was before the kinds: any backend, frames as fast as
    they are read, the oldest of ``queue_length`` dropped. The daemon builds its source with
    :func:`pbvs_companion.daemon.sources.frame_source_from_config`."""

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
        def opener() -> CvReader:
            import cv2

            target: int | str = int(source) if source.isdigit() else source
            capture = cv2.VideoCapture(target)
            if not capture.isOpened():
                capture.release()
                raise SourceError("did not open")
            if width_px:
                capture.set(cv2.CAP_PROP_FRAME_WIDTH, width_px)
            if height_px:
                capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height_px)
            return CvReader(capture, "driver" if timestamp_source == "driver" else "arrival")

        super().__init__(
            source,
            opener,
            latency_ms=latency_ms,
            queue_length=queue_length,
            backoff_max_s=backoff_max_s,
            join_timeout_s=read_timeout_s,
            # A file read as fast as possible never waits for the watchdog.
            stall_timeout_s=60.0,
        )

"""Raspberry Pi CSI cameras through picamera2 (libcamera), which ``cv2.VideoCapture`` cannot open.

picamera2 is the optional extra ``pi`` and is imported only when a ``picamera2`` source opens.
Each frame is timed by its ``SensorTimestamp`` metadata: CLOCK_MONOTONIC nanoseconds at the
start of the frame's readout, i.e. the end of the first row's exposure (picamera2 issue #821;
libcamera bug 254 for the clock); the frame's own ``ExposureTime`` (µs) gives its middle.
"""

from __future__ import annotations

import importlib.util
import threading
from typing import Any

from pbvs_companion import clock
from pbvs_companion.daemon.sources.base import RawFrame, SourceError

PICAMERA2_MISSING = (
    "picamera2 is not installed: on Raspberry Pi OS `sudo apt install python3-picamera2` and a venv "
    "made with --system-site-packages, or `pip install 'pbvs-companion[pi]'` beside python3-libcamera"
)


def picamera2_available() -> bool:
    return importlib.util.find_spec("picamera2") is not None


class PicameraReader:
    """A started Picamera2 delivering the Y (grey) plane of YUV420 frames."""

    def __init__(self, camera: Any, size: tuple[int, int]) -> None:
        self._camera = camera
        self._size = size

    def read(self, stop: threading.Event) -> RawFrame | None:
        del stop  # capture_request returns within a frame period while the camera runs
        try:
            request = self._camera.capture_request()
        except Exception as exc:  # libcamera's errors are not one type
            raise SourceError(f"picamera2 capture failed: {exc}") from None
        arrival_ns = clock.monotonic_ns()
        try:
            yuv = request.make_array("main")
            metadata = request.get_metadata()
        finally:
            request.release()
        width, height = self._size
        grey = yuv[:height, :width].copy()  # YUV420: the first `height` rows are the Y plane
        stamp = metadata.get("SensorTimestamp")
        exposure_us = metadata.get("ExposureTime")
        exposure_ns = int(exposure_us) * 1000 if exposure_us else None
        decode_ns = clock.monotonic_ns() - arrival_ns
        if not stamp or not 0 < arrival_ns - int(stamp) < 1_000_000_000:
            return RawFrame(grey, arrival_ns, "arrival", arrival_ns, exposure_ns, decode_ns)
        return RawFrame(grey, int(stamp), "sensor", arrival_ns, exposure_ns, decode_ns)

    def close(self) -> None:
        try:
            self._camera.stop()
        finally:
            self._camera.close()


def open_picamera2(index: int, size: tuple[int, int], frame_rate_hz: float) -> PicameraReader:
    if not picamera2_available():
        raise SourceError(PICAMERA2_MISSING)
    from picamera2 import Picamera2

    try:
        camera = Picamera2(index)
    except Exception as exc:
        raise SourceError(f"picamera2:{index} did not open: {exc}") from None
    try:
        config = camera.create_video_configuration(
            main={"size": size, "format": "YUV420"},
            controls={"FrameRate": frame_rate_hz},
            buffer_count=4,
        )
        camera.configure(config)
        camera.start()
    except Exception as exc:
        camera.close()
        raise SourceError(f"picamera2:{index} would not start at {size[0]}x{size[1]}: {exc}") from None
    return PicameraReader(camera, size)

"""The picamera2 source against a stand-in for picamera2's API (no Pi camera here): the Y plane
is the frame, SensorTimestamp (the end of the exposure) and the frame's ExposureTime its time."""

from __future__ import annotations

import sys
import types
from typing import ClassVar

import numpy as np
import pytest
from async_support import first_frames

from pbvs_companion import clock
from pbvs_companion.config.camera import CameraConfig
from pbvs_companion.daemon.sources import frame_source_from_config, source_problem

W, H = 64, 48
EXPOSURE_US = 8000


class _Request:
    def __init__(self, index: int, stamp_ns: int) -> None:
        self.index, self.stamp_ns, self.released = index, stamp_ns, False

    def make_array(self, stream: str) -> np.ndarray:
        assert stream == "main"
        yuv = np.zeros((H * 3 // 2, W), np.uint8)  # YUV420: Y rows, then the chroma
        yuv[:H] = self.index % 200
        yuv[H:] = 255
        return yuv

    def get_metadata(self) -> dict:
        return {"SensorTimestamp": self.stamp_ns, "ExposureTime": EXPOSURE_US}

    def release(self) -> None:
        self.released = True


class _Picamera2:
    opened: ClassVar[list[_Picamera2]] = []

    def __init__(self, index: int = 0) -> None:
        self.index, self.config, self.started, self.closed, self.frames = index, None, False, False, 0
        self.requests: list[_Request] = []
        _Picamera2.opened.append(self)

    def create_video_configuration(self, main, controls, buffer_count):
        return {"main": main, "controls": controls, "buffer_count": buffer_count}

    def configure(self, config) -> None:
        self.config = config

    def start(self) -> None:
        self.started = True

    def capture_request(self) -> _Request:
        import time

        time.sleep(1 / 30)
        self.frames += 1
        # The readout began 3 ms before the frame reached us.
        request = _Request(self.frames, clock.monotonic_ns() - 3_000_000)
        self.requests.append(request)
        return request

    def stop(self) -> None:
        self.started = False

    def close(self) -> None:
        self.closed = True


@pytest.fixture
def picamera2(monkeypatch):
    module = types.ModuleType("picamera2")
    module.Picamera2 = _Picamera2  # type: ignore[attr-defined]
    module.__spec__ = types.SimpleNamespace(name="picamera2")  # type: ignore[assignment]
    monkeypatch.setitem(sys.modules, "picamera2", module)
    monkeypatch.setattr("importlib.util.find_spec", lambda name, *a: object() if name == "picamera2" else None)
    _Picamera2.opened.clear()
    return _Picamera2


def _camera(**keys) -> CameraConfig:
    return CameraConfig(
        source="picamera2:1", width_px=W, height_px=H, fx_px=60.0, fy_px=60.0, cx_px=31.5, cy_px=23.5, **keys
    )


async def test_frames_are_the_y_plane_timed_at_the_middle_of_their_exposure(picamera2):
    camera = _camera(latency_ms=0.0, frame_rate_hz=30.0, exposure_ms=2.0)
    assert source_problem(camera) is None
    source = frame_source_from_config(camera)
    frames, health = await first_frames(source, 3)
    cam = picamera2.opened[0]
    assert cam.index == 1
    assert cam.config["main"] == {"size": (W, H), "format": "YUV420"}
    assert cam.config["controls"] == {"FrameRate": 30.0}
    assert cam.closed
    assert all(r.released for r in cam.requests)
    assert health.timestamp_kind == "sensor"
    for frame in frames:
        assert frame.gray.shape == (H, W)
        assert int(frame.gray[0, 0]) != 255  # the Y plane, not the chroma below it
    by_value = {r.index % 200: r for r in cam.requests}
    for frame in frames:
        request = by_value[int(frame.gray[0, 0])]
        # The frame's own exposure (8 ms), not the configured 2 ms: half of it before the stamp.
        assert frame.t_exposure_ns == request.stamp_ns - EXPOSURE_US * 1000 // 2


def test_where_picamera2_is_missing_the_source_says_how_to_install_it(monkeypatch):
    monkeypatch.setattr("importlib.util.find_spec", lambda name, *a: None)
    problem = source_problem(_camera())
    assert problem is not None
    assert problem.startswith("picamera2 is not installed")
    assert "pbvs-companion[pi]" in problem

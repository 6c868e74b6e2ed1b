"""The cv2.VideoCapture frame source: frames from a real file, stamping, reopen with backoff."""

from __future__ import annotations

import asyncio

import cv2
import numpy as np

from pbvs_companion.daemon.frames import VideoCaptureSource
from pbvs_companion.reconnect import LinkState


def _write_video(path, frames=20):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    assert writer.isOpened()
    for i in range(frames):
        image = np.full((240, 320, 3), i * 10 % 255, np.uint8)
        writer.write(image)
    writer.release()


async def test_frames_flow_in_order_stamped_at_exposure(tmp_path):
    path = tmp_path / "clip.avi"
    _write_video(path)
    source = VideoCaptureSource(str(path), latency_ms=60.0, queue_length=64)
    await source.start()
    try:
        frames = [await asyncio.wait_for(source.next_frame(), 5.0) for _ in range(10)]
    finally:
        await source.stop()
    assert [f.seq for f in frames] == list(range(10))
    assert all(f.gray.ndim == 2 and f.gray.shape == (240, 320) for f in frames)
    assert all(f.t_arrival_ns - f.t_exposure_ns == 60_000_000 for f in frames)
    assert source.health().frames >= 10


async def test_missing_device_is_retried_with_backoff_and_never_raises(tmp_path):
    source = VideoCaptureSource(str(tmp_path / "no-such-camera.avi"), latency_ms=0.0, backoff_max_s=0.2)
    await source.start()
    try:
        await asyncio.sleep(1.0)
        health = source.health()
    finally:
        await source.stop()
    assert health.frames == 0
    assert health.reopens >= 2
    assert health.state in (LinkState.DOWN, LinkState.CONNECTING)

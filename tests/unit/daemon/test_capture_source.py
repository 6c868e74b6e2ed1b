"""The camera shell (daemon/sources/base.py) with scripted readers: the newest-frame slot, the
stall watchdog, a reader blocked in read() abandoned, refused frame sizes, and what each stamp
kind means for the exposure's middle."""

from __future__ import annotations

import asyncio
import threading

import numpy as np
import pytest

from pbvs_companion import clock
from pbvs_companion.daemon.sources.base import CaptureSource, RawFrame, SourceError, exposure_mid_ns
from pbvs_companion.reconnect import LinkState


class ScriptedReader:
    """Frames every ``period_s``; after ``count`` frames it hangs (``hang``) or ends."""

    def __init__(self, *, period_s=0.002, count=10**9, hang=False, size=(64, 48), kind="arrival"):
        self.period_s, self.count, self.hang, self.size, self.kind = period_s, count, hang, size, kind
        self.read_count = 0
        self.closed = False
        self.release = threading.Event()
        self.hanging = threading.Event()
        self.hung_at_ns = 0

    def read(self, stop):
        if self.read_count >= self.count:
            if self.hang:
                self.hung_at_ns = clock.monotonic_ns()
                self.hanging.set()
                self.release.wait(10.0)  # a driver stuck in read(), deaf to stop
            return None
        stop.wait(self.period_s)
        self.read_count += 1
        now = clock.monotonic_ns()
        image = np.full((self.size[1], self.size[0]), self.read_count % 256, np.uint8)
        return RawFrame(image, now - 1_000_000, self.kind, now, exposure_ns=4_000_000)

    def close(self):
        self.closed = True


def _source(readers, **kw):
    opened = []

    def opener():
        if not readers:
            raise SourceError("no more readers")
        opened.append(readers.pop(0))
        return opened[-1]

    kw.setdefault("latency_ms", 0.0)
    return CaptureSource("scripted", opener, backoff_max_s=0.05, **kw), opened


def test_each_stamp_kind_to_the_middle_of_the_exposure():
    image = np.zeros((2, 2), np.uint8)
    arrival = RawFrame(image, 1_000_000_000, "arrival", 1_000_000_000)
    sensor = RawFrame(image, 1_000_000_000, "sensor", 1_020_000_000, exposure_ns=8_000_000)
    sensor_unknown = RawFrame(image, 1_000_000_000, "sensor", 1_020_000_000)
    # Arrival and driver stamps: the configured latency back from the stamp.
    assert exposure_mid_ns(arrival, 60_000_000, 5_000_000) == 940_000_000
    # A sensor stamp is the end of exposure: half the frame's own exposure back, then the residual.
    assert exposure_mid_ns(sensor, 0, 5_000_000) == 996_000_000
    assert exposure_mid_ns(sensor, 1_000_000, 5_000_000) == 995_000_000
    assert exposure_mid_ns(sensor_unknown, 0, 5_000_000) == 997_500_000


async def test_the_slot_hands_the_newest_frame_and_counts_the_rest_dropped():
    source, _ = _source([ScriptedReader(period_s=0.002)])
    await source.start()
    taken = []
    try:
        for _ in range(10):
            taken.append(await asyncio.wait_for(source.next_frame(), 5.0))
            await asyncio.sleep(0.03)  # a slow consumer: ~15 frames arrive meanwhile
        health = source.health()
    finally:
        await source.stop()
    seqs = [f.seq for f in taken]
    assert seqs == sorted(seqs)
    assert seqs[-1] - seqs[0] > 3 * len(seqs)  # it skipped ahead, never queued behind
    assert health.dropped >= health.frames - len(taken) - 1 - 1
    assert health.dropped > 0
    assert health.timestamp_kind == "arrival"
    assert (health.width_px, health.height_px) == (64, 48)


async def test_a_lossless_source_waits_for_the_reader_of_each_frame():
    source, _ = _source([ScriptedReader(period_s=0.0, count=30)], lossless=True)
    await source.start()
    try:
        taken = []
        for _ in range(30):
            taken.append(await asyncio.wait_for(source.next_frame(), 5.0))
            await asyncio.sleep(0.002)
        health = source.health()
    finally:
        await source.stop()
    assert [f.seq for f in taken] == list(range(30))
    assert health.dropped == 0


async def test_a_reader_hung_in_read_is_a_stall_counted_once_and_is_replaced():
    hung = ScriptedReader(count=5, hang=True)
    fresh = ScriptedReader()
    # The stall timeout is five times the quiet check below, so a busy host's scheduling cannot
    # count a stall before the reader has really hung that long.
    source, opened = _source([hung, fresh], stall_timeout_s=0.5)
    await source.start()
    try:
        # The slot hands only the newest frame, so a busy consumer need not see all five: wait for
        # the reader to have delivered them, then for a moment well inside the stall timeout.
        frame = await asyncio.wait_for(source.next_frame(), 5.0)
        while frame.seq < 4:
            frame = await asyncio.wait_for(source.next_frame(), 5.0)
        assert await asyncio.to_thread(hung.hanging.wait, 5.0)
        await asyncio.sleep(0.1)
        quiet_s = (clock.monotonic_ns() - hung.hung_at_ns) / 1e9
        # A host too busy to wake us within the timeout may rightly have counted the stall.
        assert source.health().stalls == 0 or quiet_s >= 0.5
        # The new reader delivers within the stall timeout plus a watchdog period or two.
        frame = await asyncio.wait_for(source.next_frame(), 3.0)
        assert frame.seq >= 5
        assert opened == [hung, fresh]
        await asyncio.sleep(0.5)  # frames flow: no further stall is counted
        health = source.health()
    finally:
        hung.release.set()
        await source.stop()
    assert health.stalls == 1
    assert health.reopens >= 1
    assert health.state is LinkState.UP
    assert health.frames > 10
    await asyncio.sleep(0.05)
    assert hung.closed  # the abandoned thread closed its reader once the driver let go


async def test_frames_of_another_size_are_refused_and_the_source_retried():
    readers = [ScriptedReader(size=(320, 240)) for _ in range(50)]
    source, opened = _source(readers, expected_size=(1920, 1080))
    await source.start()
    try:
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(source.next_frame(), 0.4)
        health = source.health()
    finally:
        await source.stop()
    assert health.frames == 0
    assert health.errors >= 2
    assert len(opened) >= 2
    assert health.last_error == "delivers 320x240 frames, camera.width_px x height_px is 1920x1080"


async def test_arrival_stamps_override_a_better_stamp_when_configured():
    source, _ = _source([ScriptedReader(kind="sensor")], arrival_stamps=True, latency_ms=10.0)
    await source.start()
    try:
        frame = await asyncio.wait_for(source.next_frame(), 5.0)
        health = source.health()
    finally:
        await source.stop()
    assert health.timestamp_kind == "arrival"
    assert frame.t_arrival_ns - frame.t_exposure_ns == 10_000_000


def test_the_ffmpeg_options_are_opencvs_key_value_pairs():
    from pbvs_companion.daemon.sources.opencv import ffmpeg_options

    # OPENCV_FFMPEG_CAPTURE_OPTIONS: "key;value" pairs joined by "|" (av_dict_parse_string(..., ";", "|")).
    pairs = dict(item.split(";") for item in ffmpeg_options("udp").split("|"))
    assert pairs["rtsp_transport"] == "udp"
    assert pairs["fflags"] == "nobuffer"
    assert pairs["flags"] == "low_delay"
    assert pairs["max_delay"] == "0"
    assert "rtsp_transport" not in ffmpeg_options(None)
    assert "probesize" not in ffmpeg_options("tcp", quick_probe=False)


def test_a_camera_password_never_reaches_the_log():
    from pbvs_companion.daemon.sources.opencv import redact

    assert redact("rtsp://admin:s3cret@10.0.0.9:554/ch1") == "rtsp://admin:***@10.0.0.9:554/ch1"
    assert redact("rtsp://192.168.144.25:8554/main.264") == "rtsp://192.168.144.25:8554/main.264"
    from pbvs_companion.config.camera import CameraConfig
    from pbvs_companion.daemon.sources import frame_source_from_config

    source = frame_source_from_config(CameraConfig(source="rtsp://admin:s3cret@10.0.0.9:554/ch1"))
    assert "s3cret" not in source.name


def test_a_stream_clock_keeps_the_send_times_of_a_backlog():
    from pbvs_companion.daemon.sources.base import StreamClock

    period = 33_333_333
    clock_ = StreamClock()
    # 30 frames read as they come, 20 ms after they were sent; then the reader stalls for 1 s and
    # drains the backlog 5 ms apart; one presentation time repeats on the way.
    arrivals = [i * period + 20_000_000 for i in range(30)]
    arrivals += [30 * period + 1_000_000_000 + 5_000_000 * k for k in range(30)]
    pts = [i * period for i in range(60)]
    pts[45] = pts[44]
    mapped = [clock_.map(p, a) for p, a in zip(pts, arrivals, strict=True)]
    stamps = [m[0] for m in mapped]
    behind = [m[1] for m in mapped]
    assert stamps[:45] == [p + 20_000_000 for p in pts[:45]]  # the send times plus the least delay
    assert max(behind[:30]) == 0
    assert behind[30] > 950_000_000  # the first frame of the backlog: a second behind
    # Draining: less behind with each frame, and a repeated time does not make it forget.
    assert behind[50] == arrivals[50] - pts[50] - 20_000_000 > 400_000_000
    # A sender that restarts its clock starts a new mapping.
    assert clock_.map(0, 10_000_000_000) == (10_000_000_000, 0)

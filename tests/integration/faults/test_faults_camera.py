"""Camera faults: the sim camera stalls, then its reads fail; a real capture device disappears."""

from __future__ import annotations

import asyncio
import os

import numpy as np
import pytest
from faults_support import (
    NS,
    FaultRun,
    daemon_alive,
    fast_scenario,
    fix_times_ns,
    run_fault_script,
    unbacked_gps_inputs,
)

from pbvs_companion.daemon.frames import VideoCaptureSource
from pbvs_companion.reconnect import LinkState

pytestmark = pytest.mark.integration

OUTAGE_S = 3.0
AFTER_S = 9.0
MAX_AGE_MS = 250.0
RESUME_DEADLINE_S = 2.0


def test_camera_stall_then_errors(tmp_path):
    events: dict = {"faults": []}

    async def script(run: FaultRun) -> None:
        daemon, camera, w = run.daemon, run.camera, run.w
        events["peer"] = run.peer
        await w.wait_for_tracking()
        for flag in ("paused", "failing"):
            before = daemon.counters.fixes
            start = w.now_s()
            setattr(camera, flag, True)
            await w.sleep_until(start + OUTAGE_S)
            setattr(camera, flag, False)
            end = w.now_s()
            events["faults"].append((flag, start, end, before))
            await w.sleep_until(end + AFTER_S)
        events["camera_errors"] = camera.errors
        events["dead_tasks"] = daemon_alive(daemon)

    record = tmp_path / "run.pbvsrec"
    result, w = run_fault_script(tmp_path, script, fast_scenario(jitter=False), record)
    fix_s = np.array([(t - w.t0_ns) / NS for t in fix_times_ns(record)])
    assert not unbacked_gps_inputs(events["peer"], fix_times_ns(record), MAX_AGE_MS)
    for flag, start, end, before in events["faults"]:
        assert before >= 10, flag
        down = w.first(start, lambda s: s.status_file.get("camera") == "down")
        assert down is not None, flag
        # stall_timeout_s (1 s) plus the status poll
        assert down.t_s - start <= 1.0 + 0.5, (flag, down.t_s - start)
        # ... and the servo says it has lost the landmark rather than claim TRACK on no frames.
        lost = w.first(start, lambda s: s.status_file.get("state") in ("LOST", "SEARCH"))
        assert lost is not None, flag
        assert lost.t_s < end, flag
        # Frames in flight at the fault (latency ~60 ms) may still be fixed; nothing after them.
        assert not np.any((fix_s > start + 0.2) & (fix_s < end)), flag
        late = [
            r
            for r in events["peer"].messages("GPS_INPUT")
            if r.msg.fix_type >= 3 and start + 0.2 + MAX_AGE_MS / 1000 + 0.05 < (r.t_ns - w.t0_ns) / NS < end
        ]
        assert late == [], flag
        resumed = fix_s[fix_s > end]
        assert resumed.size, flag
        delay_s = float(resumed[0] - end)
        # Tracking (a fix) within 2 s of the camera's return.
        assert delay_s <= RESUME_DEADLINE_S, (flag, delay_s)
        up = w.first(end, lambda s: s.status_file.get("camera") == "up")
        assert up is not None, flag
        # The GCS hears of the loss and of the recovery (STATUSTEXT through the FC).
        texts = [((r.t_ns - w.t0_ns) / NS, r.msg.text) for r in events["peer"].messages("STATUSTEXT")]
        assert any(start < t <= down.t_s + 0.5 and text.startswith("PBVS camera lost") for t, text in texts), flag
        assert any(end < t <= up.t_s + 0.5 and text.startswith("PBVS camera up") for t, text in texts), flag
        assert "camera_source" in down.status_file, flag
    assert events["camera_errors"] > 20  # 3 s at 15 fps, counted
    assert result.status["errors"]["camera_errors"] == events["camera_errors"]
    assert events["dead_tasks"] == []
    assert result.status["counters"]["task_restarts"] == 0


async def test_capture_device_disappears_and_is_reopened_with_backoff(tmp_path):
    import cv2

    video = tmp_path / "video0.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for i in range(5):
        writer.write(np.full((48, 64, 3), i * 40, dtype=np.uint8))
    writer.release()
    hidden = tmp_path / "unplugged.avi"
    source = VideoCaptureSource(str(video), latency_ms=0.0, backoff_max_s=0.4)
    await source.start()
    try:
        first = await asyncio.wait_for(source.next_frame(), 10.0)
        assert first.gray.shape == (48, 64)
        os.rename(video, hidden)  # the device node goes away
        loop = asyncio.get_running_loop()
        t_gone = loop.time()
        await asyncio.sleep(0.3)  # frames already read from the open file
        frames_gone = source.health().frames
        reopens_gone = source.health().reopens
        # It fails to open, with growing waits, never raising.
        while source.health().reopens < reopens_gone + 4 and loop.time() - t_gone < 10.0:  # noqa: ASYNC110
            await asyncio.sleep(0.05)
        health = source.health()
        assert health.reopens >= reopens_gone + 4
        assert health.frames == frames_gone  # nothing delivered while the device is gone
        assert health.state in (LinkState.DOWN, LinkState.CONNECTING)
        assert health.errors >= 3
        os.rename(hidden, video)  # plugged back in
        t_back = loop.time()
        seq_before = source.health().frames
        while source.health().frames <= seq_before and loop.time() - t_back < 10.0:  # noqa: ASYNC110
            await asyncio.sleep(0.05)
        # The backoff is capped at 0.4 s: frames within the cap plus an open.
        assert source.health().frames > seq_before
        assert loop.time() - t_back < 0.4 + 2.0
    finally:
        await source.stop()
    assert video.name == "video0.avi"

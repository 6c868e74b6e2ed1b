"""The RTSP source against a real RTSP server on loopback (gst-rtsp-server, 1920x1080 H.264 at
30 fps): camera-check's figures, and a server killed for 5 s and restarted. Speed is measured in
tools/camera_bench.py and docs/cameras.md; the bounds here are the functional ones, loose."""

from __future__ import annotations

import asyncio
import json

import pytest
from rtsp_support import clip, server

from pbvs_companion import clock
from pbvs_companion.cli import main
from pbvs_companion.config.camera import CameraConfig
from pbvs_companion.daemon.sources import frame_source_from_config
from pbvs_companion.reconnect import LinkState
from pbvs_companion.sim.loop_gaps import loop_gaps

pytestmark = pytest.mark.integration

OUTAGE_S = 5.0
RESUME_WITHIN_S = 3.0
# An open or read on the loop would stall it for seconds (the open timeout is 5 s); a loaded
# 2-core host delays a 5 ms sleep by tens of ms on its own.
LOOP_GAP_BOUND_S = 0.25


@pytest.fixture(scope="module")
def rtsp():
    srv = server(clip())
    srv.start()
    yield srv
    srv.kill()


def test_camera_check_reports_the_stream(rtsp, capsys):
    status = main(["camera-check", rtsp.url, "--seconds", "3", "--json"])
    assert status == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (report["width_px"], report["height_px"]) == (1920, 1080)
    # Timed by the stream's own presentation times, not by when this host read them.
    assert report["timestamp_kind"] == "stream"
    assert report["stamp_jitter_ms"]["p50"] < report["arrival_jitter_ms"]["p50"]
    assert report["frames"] >= 45  # 3 s at 30 fps, with room for a loaded host
    assert report["fps"] >= 20.0
    assert report["dropped"] <= 0.05 * report["frames"]
    assert report["stalls"] == 0
    assert report["reopens"] == 0
    for key in ("arrival_jitter_ms", "stamp_jitter_ms", "decode_ms", "handoff_age_ms"):
        assert report[key]["p50"] is not None
        assert 0.0 <= report[key]["p50"] <= report[key]["p99"]
    # The newest frame is handed over, never one queued behind it: a few periods at worst here.
    assert report["handoff_age_ms"]["p50"] < 100.0


def test_camera_check_refuses_a_url_nobody_serves(capsys):
    status = main(["camera-check", "rtsp://127.0.0.1:9/main.264", "--seconds", "1"])
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("pbvs-companion camera-check: error: rtsp://127.0.0.1:9/main.264 did not open")


async def test_server_killed_and_restarted_stalls_reopens_and_resumes():
    srv = server(clip())
    srv.start()
    camera = CameraConfig(source=srv.url, stall_timeout_s=1.0)
    source = frame_source_from_config(camera)
    async with loop_gaps() as gaps:
        await source.start()
        try:
            for _ in range(15):
                await asyncio.wait_for(source.next_frame(), 10.0)
            assert source.health().state is LinkState.UP
            frames_before = source.health().frames
            del gaps[:]
            await asyncio.to_thread(srv.kill)  # off the loop: the gaps measured are the camera's
            await asyncio.sleep(OUTAGE_S)
            during = source.health()
            await asyncio.to_thread(srv.start)
            restarted_ns = clock.monotonic_ns()
            while source.health().frames == during.frames and clock.monotonic_ns() - restarted_ns < 10e9:  # noqa: ASYNC110
                await asyncio.sleep(0.02)
            resumed_s = (clock.monotonic_ns() - restarted_ns) / 1e9
            after = source.health()
        finally:
            await source.stop()
            srv.kill()
    assert during.frames - frames_before <= 30  # what was in flight at the kill, then nothing
    assert during.state is not LinkState.UP
    assert during.stalls >= 1
    assert during.reopens >= 1
    assert "did not open" in (during.last_error or "") or "no frame" in (during.last_error or "")
    assert after.frames > during.frames
    assert resumed_s <= RESUME_WITHIN_S, resumed_s
    assert after.state is LinkState.UP
    # The opens and reads ran in the camera's thread: the loop kept turning throughout.
    assert max(gaps) < LOOP_GAP_BOUND_S, max(gaps)


async def test_a_server_that_accepts_but_never_answers_does_not_block_the_loop():
    import socket

    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(4)  # accepts the TCP connection, never speaks RTSP
    url = f"rtsp://127.0.0.1:{listener.getsockname()[1]}/main.264"
    source = frame_source_from_config(CameraConfig(source=url, stall_timeout_s=1.0))
    async with loop_gaps() as gaps:
        await source.start()
        try:
            await asyncio.sleep(1.5)
            health = source.health()
        finally:
            await source.stop()
            listener.close()
    assert health.frames == 0
    assert health.state is LinkState.CONNECTING  # still inside the 5 s open timeout, in its thread
    assert max(gaps) < LOOP_GAP_BOUND_S, max(gaps)

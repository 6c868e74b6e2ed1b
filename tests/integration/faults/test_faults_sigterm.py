"""SIGTERM: ``pbvs-companion run`` against emulator and peer subprocesses exits cleanly within 2 s."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from faults_support import spawn_cli, stop_process, write_config

from pbvs_companion.daemon.recorder import read_records

pytestmark = pytest.mark.integration

# A loaded 2-core machine: generous start-up, an exact budget for the stop.
_START_TIMEOUT_S = 30.0
_STOP_BUDGET_S = 2.0


def _write_video(path: Path) -> None:
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (320, 240))
    assert writer.isOpened()
    rng = np.random.default_rng(0)
    for _ in range(20):
        writer.write(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8))
    writer.release()


def _wait_for_status(path: Path, deadline_s: float, *, camera: bool) -> dict:
    status: dict = {}
    while time.monotonic() < deadline_s:
        try:
            status = json.loads(path.read_text(encoding="utf-8"))
        except (FileNotFoundError, json.JSONDecodeError):
            status = {}
        up = status.get("gimbal_link") == "up" and status.get("fc_link") == "up"
        if up and (status.get("camera") == "up" or not camera):
            return status
        time.sleep(0.1)
    return status


@pytest.mark.parametrize("camera", ["video", "missing"])
def test_sigterm_exits_cleanly_within_2_s_with_the_recorder_flushed(tmp_path, camera):
    # A missing camera is a device that is not plugged in (retried); a missing video file is a
    # config error that check-config and run refuse.
    video = tmp_path / "camera.avi" if camera == "video" else Path("/dev/video63")
    if camera == "video":
        _write_video(video)
    link = tmp_path / "gimbal-tty"
    emulator = spawn_cli("gimbal-emulator", "--pty", "--link", str(link))
    peer = spawn_cli("fc-peer", "--listen", "udp:127.0.0.1:0", "--position", "26.05475,119.19800,16.0")
    daemon: subprocess.Popen[str] | None = None
    try:
        assert emulator.stdout is not None
        assert peer.stdout is not None
        assert emulator.stdout.readline().strip()
        listening = peer.stdout.readline().strip()
        assert listening.startswith("listening on udp:127.0.0.1:"), listening
        port = int(listening.rsplit(":", 1)[1])
        status_path = tmp_path / "status.json"
        record = tmp_path / "flight.pbvsrec"
        config = write_config(
            tmp_path / "pbvs.toml",
            f"""
            kind = "aruco"
            size_m = 1.0
            [camera]
            source = "{video}"
            width_px = 320
            height_px = 240
            fx_px = 343.0
            fy_px = 343.0
            cx_px = 159.5
            cy_px = 119.5
            [gimbal.stm32]
            serial_url = "{link}"
            [vision]
            detector = "aruco"
            [fc]
            endpoint = "udpout:127.0.0.1:{port}"
            [daemon]
            status_file = "{status_path}"
            status_interval_s = 0.2
            log_level = "INFO"
            """,
        )
        daemon = spawn_cli("run", "--config", str(config), "--record", str(record))
        status = _wait_for_status(status_path, time.monotonic() + _START_TIMEOUT_S, camera=camera == "video")
        assert daemon.poll() is None, daemon.communicate()[1]
        assert status.get("gimbal_link") == "up", status
        assert status.get("fc_link") == "up", status
        assert status.get("camera") == ("up" if camera == "video" else "down"), status
        t_sent = time.monotonic()
        daemon.send_signal(signal.SIGTERM)
        try:
            code = daemon.wait(_STOP_BUDGET_S + 5.0)
        except subprocess.TimeoutExpired:
            pytest.fail("the daemon did not exit within 7 s of SIGTERM")
        stop_s = time.monotonic() - t_sent
        _, stderr = daemon.communicate()
        assert code == 0, stderr
        assert "Traceback" not in stderr, stderr
        assert stop_s <= _STOP_BUDGET_S, f"exit took {stop_s:.2f} s"
        records = list(read_records(record))
        assert records[0]["kind"] == "header"
        assert "config" in records[0]
        kinds = {r["kind"] for r in records}
        assert {"ImuSample", "BaroSample", "JointAngles"} <= kinds, kinds
        # The last record is the daemon's own "stopped" event: everything before it was flushed.
        assert records[-1]["kind"] == "daemon"
        assert records[-1]["state"] == "stopped"
        # Closed, not just flushed: the gzip trailer is there (gzip -t would pass).
        import gzip

        with gzip.open(record, "rb") as handle:
            handle.read()
        final = json.loads(status_path.read_text(encoding="utf-8"))
        assert final["gimbal_link"] == "down"  # the last status is written after the links stop
        assert not [p for p in os.listdir(tmp_path) if p.startswith(".status.json.")]
    finally:
        if daemon is not None:
            stop_process(daemon)
        stop_process(peer)
        stop_process(emulator)

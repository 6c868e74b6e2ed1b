"""The daemon with an RTSP camera (the shipped sim config, its peers' addresses filled in) whose
server is killed for 5 s and restarted: the camera stalls and is reopened in its own thread while
the gimbal's IMU and the FC link carry on; the status file and a STATUSTEXT say so."""

from __future__ import annotations

import asyncio
import itertools
import json
import time
import tomllib
from pathlib import Path

import pytest
from rtsp_support import clip, server

from pbvs_companion.config import parse_config
from pbvs_companion.config.gimbal import Stm32Config
from pbvs_companion.daemon.app import Daemon
from pbvs_companion.reconnect import LinkState
from pbvs_companion.sim.fc_peer import AutopilotPeer
from pbvs_companion.sim.gimbal_emulator import GimbalEmulator

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[3]
OUTAGE_S = 5.0
RESUME_WITHIN_S = 3.0
# The IMU arrives every 5 ms; an open or a read on the loop would hold it up for seconds. A loaded
# 2-core host delays the loop by tens of ms on its own (tools/camera_bench.py measures it).
IMU_GAP_BOUND_S = 0.25


def _config(tmp_path: Path, camera_url: str, gimbal_path: Path, fc_port: int):
    data = tomllib.loads((REPO / "config" / "sim.toml").read_text())
    data["camera"]["source"] = camera_url
    data["gimbal"]["stm32"]["serial_url"] = str(gimbal_path)
    data["fc"]["endpoint"] = f"udpout:127.0.0.1:{fc_port}"
    data["daemon"]["status_file"] = str(tmp_path / "status.json")
    return parse_config(data)


async def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        await asyncio.sleep(0.02)
    return True


async def test_the_camera_reopens_while_the_imu_and_fc_carry_on(tmp_path):
    srv = server(clip())
    srv.start()
    gimbal_path = tmp_path / "gimbal0"
    emulator = GimbalEmulator(Stm32Config(serial_url=str(gimbal_path)), pty_link=gimbal_path)
    peer = AutopilotPeer("udp:127.0.0.1:0")
    await emulator.start()
    await peer.start()
    config = _config(tmp_path, srv.url, gimbal_path, peer.port)
    daemon = Daemon(config)
    imu_times: list[float] = []
    on_imu = daemon.pipeline.on_imu

    def timed_on_imu(sample):
        imu_times.append(time.monotonic())
        on_imu(sample)

    daemon.pipeline.on_imu = timed_on_imu
    status_path = tmp_path / "status.json"
    await daemon.start()
    try:
        assert await _wait(lambda: daemon.counters.frames >= 30 and len(imu_times) > 100, 20.0)
        killed = time.monotonic()
        await asyncio.to_thread(srv.kill)  # off the loop: the gaps measured are the daemon's
        await asyncio.sleep(OUTAGE_S)
        during = daemon.frames.health()
        status_during = json.loads(status_path.read_text())
        await asyncio.to_thread(srv.start)
        restarted = time.monotonic()
        frames = daemon.counters.frames
        assert await _wait(lambda: daemon.counters.frames > frames, 10.0)
        resumed_s = time.monotonic() - restarted
        assert await _wait(lambda: json.loads(status_path.read_text())["camera"] == "up", 3.0)
        after = daemon.frames.health()
        imu_gaps = [b - a for a, b in itertools.pairwise(imu_times) if a >= killed]
        sent_during = [r for r in peer.received if killed <= r.t_ns / 1e9 <= restarted]
    finally:
        await daemon.stop()
        await peer.stop()
        await emulator.stop()
        srv.kill()
    assert during.state is not LinkState.UP
    assert during.stalls >= 1
    assert during.reopens >= 1
    assert status_during["camera"] == "down"
    assert status_during["camera_source"]["stalls"] >= 1
    assert resumed_s <= RESUME_WITHIN_S, resumed_s
    assert after.state is LinkState.UP
    # The IMU was handled throughout, the FC heard the daemon throughout.
    assert imu_gaps
    assert max(imu_gaps) < IMU_GAP_BOUND_S, max(imu_gaps)
    assert sum(1 for r in sent_during if r.type == "HEARTBEAT") >= OUTAGE_S - 1
    texts = [r.msg.text for r in peer.messages("STATUSTEXT")]
    assert any(t.startswith("PBVS camera lost") for t in texts), texts
    assert any(t.startswith("PBVS camera up") for t in texts), texts

"""The recorder never stands between a fix and the FC: an unwritable record directory, then a full
disk, in a ``sim --record`` flight; and ``run`` with an unwritable record directory and status file."""

from __future__ import annotations

import errno
import json
import logging
import os
import signal
import time
from pathlib import Path

import pytest
from faults_support import (
    NS,
    FaultRun,
    daemon_alive,
    fast_scenario,
    run_fault_script,
    spawn_cli,
    stop_process,
    write_config,
)

from pbvs_companion.daemon import recorder as recorder_module
from pbvs_companion.daemon.recorder import ReadState, iter_entries
from pbvs_companion.replay import replay_file

pytestmark = pytest.mark.integration

_OPEN = recorder_module.open_record_file
CLEAN_S = 6.0
FULL_S = 12.0
# The recorder retries a file it could not open every 5 s, and flushes once a second.
REOPEN_S = 5.0
FLUSH_S = 1.0


class FillingDisk:
    """The recorder's file on a disk that fills: while ``full`` a write lands half, then ENOSPC."""

    full = False

    def __init__(self, path: Path, mode: str) -> None:
        self._file = _OPEN(path, mode)

    def write(self, data) -> int:
        if FillingDisk.full:
            self._file.write(bytes(data[: len(data) // 2]))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._file.write(data)

    def __getattr__(self, name):
        return getattr(self._file, name)


def _fix3_times_s(peer, t0_ns: int) -> list[float]:
    return [(r.t_ns - t0_ns) / NS for r in peer.messages("GPS_INPUT") if r.msg.fix_type >= 3]


def _rate_hz(times_s: list[float], start_s: float, end_s: float) -> float:
    return sum(start_s <= t < end_s for t in times_s) / (end_s - start_s)


def test_unwritable_then_full_disk_keeps_fixes_flowing_and_recording_resumes(tmp_path, monkeypatch, caplog):
    caplog.set_level(logging.WARNING, logger=recorder_module.__name__)
    FillingDisk.full = False
    monkeypatch.setattr(recorder_module, "open_record_file", FillingDisk)
    blocker = tmp_path / "var"
    blocker.write_text("a file where the record directory should be")
    record = blocker / "records" / "flight.pbvsrec"
    events: dict = {}

    async def script(run: FaultRun) -> None:
        daemon, w = run.daemon, run.w
        events.update(peer=run.peer, t0_ns=run.t0_ns)
        await w.wait_for_tracking()
        unwritable = w.now_s()
        await w.sleep_until(unwritable + CLEAN_S)
        events["dropped_unwritable"] = daemon.status()["errors"]["recorder_dropped"]
        blocker.unlink()  # the operator makes the directory
        writable = w.now_s()
        await w.sleep_until(writable + REOPEN_S + FLUSH_S + CLEAN_S)
        FillingDisk.full = True
        full = w.now_s()
        await w.sleep_until(full + FULL_S)
        FillingDisk.full = False
        freed = w.now_s()
        await w.sleep_until(freed + CLEAN_S)
        events["phases"] = (unwritable, writable, full, freed, w.now_s())
        events["dropped"] = daemon.status()["errors"]["recorder_dropped"]
        events["dead_tasks"] = daemon_alive(daemon)

    result, _ = run_fault_script(tmp_path, script, fast_scenario(60.0, jitter=False), record)
    unwritable, writable, full, freed, end = events["phases"]
    times = _fix3_times_s(events["peer"], events["t0_ns"])
    clean_start = writable + REOPEN_S + FLUSH_S
    clean = _rate_hz(times, clean_start, clean_start + CLEAN_S)
    assert clean >= 8.0, clean  # fc.output.rate_hz is 10
    # The same rate while nothing can be written: not a fix held up by the recorder.
    assert _rate_hz(times, unwritable, writable) >= 0.9 * clean
    assert _rate_hz(times, full, freed) >= 0.9 * clean
    assert _rate_hz(times, freed, end) >= 0.9 * clean
    assert events["dead_tasks"] == []
    assert result.status["counters"]["task_restarts"] == 0

    # What it could not write it dropped and counted; it said so, at most once a minute.
    assert events["dropped_unwritable"] >= CLEAN_S * 200  # the gimbal's IMU alone is 200 Hz
    assert events["dropped"] > events["dropped_unwritable"] + FULL_S * 200
    messages = [r.getMessage() for r in caplog.records if r.name == recorder_module.__name__]
    failing = [m for m in messages if "cannot write" in m]
    assert 1 <= len(failing) <= 1 + int((end - unwritable) // 60.0), messages
    assert any("again" in m for m in messages), messages
    assert not any(r.exc_info for r in caplog.records if r.name == recorder_module.__name__)

    # And it recorded again when it could, in one readable file: replay takes it end to end.
    state = ReadState()
    entries = list(iter_entries(record, state))
    assert not state.cut_off
    imu_s = [(e.record["t_ns"] - events["t0_ns"]) / NS for e in entries if e.record["kind"] == "ImuSample"]
    assert min(imu_s) <= writable + REOPEN_S + FLUSH_S
    assert not [t for t in imu_s if full + FLUSH_S < t < freed - FLUSH_S]
    assert sum(t > freed + FLUSH_S for t in imu_s) >= (CLEAN_S - 2 * FLUSH_S) * 200
    gaps = [e.record for e in entries if e.record["kind"] == "gap"]
    assert len(gaps) == 2
    assert sum(g["dropped"] for g in gaps) == state.dropped
    replay = replay_file(record)
    assert replay.dropped == state.dropped
    assert replay.report["fixes"] > 0


def test_run_with_an_unwritable_record_dir_and_status_file_keeps_flying(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a regular file where the directories should be")
    heard = tmp_path / "peer.jsonl"
    peer = spawn_cli("fc-peer", "--listen", "udp:127.0.0.1:0", "--record", str(heard))
    daemon = None
    try:
        assert peer.stdout is not None
        port = int(peer.stdout.readline().strip().rsplit(":", 1)[1])
        config = write_config(
            tmp_path / "pbvs.toml",
            f"""
            [camera]
            source = "/dev/video63"
            [gimbal.stm32]
            serial_url = "{tmp_path / "no-gimbal"}"
            [fc]
            endpoint = "udpout:127.0.0.1:{port}"
            [daemon]
            status_file = "{blocker}/status.json"
            status_interval_s = 0.2
            record_dir = "{blocker}/records"
            """,
        )
        daemon = spawn_cli("run", "--config", str(config))
        deadline = time.monotonic() + 30.0
        heartbeats = 0
        while time.monotonic() < deadline and daemon.poll() is None:
            time.sleep(0.5)
            lines = heard.read_text().splitlines() if heard.exists() else []
            heartbeats = sum(json.loads(line).get("msg") == "HEARTBEAT" for line in lines)
            if heartbeats >= 5:
                break
        # Still up and talking to the FC: no exit 1, no restart loop.
        assert daemon.poll() is None, daemon.communicate()[1]
        assert heartbeats >= 5
        time.sleep(2.0)  # ten more status writes, a few more record flushes, all failing
        daemon.send_signal(signal.SIGTERM)
        code = daemon.wait(10.0)
        _, err = daemon.communicate()
        assert code == 0, err
        assert "Traceback" not in err
        lines = err.splitlines()
        assert sum("cannot write the status file" in line for line in lines) == 1, err
        assert sum("recorder: cannot write" in line for line in lines) == 1, err
    finally:
        for proc in (daemon, peer):
            if proc is not None:
                stop_process(proc)

"""Recorder round trip, cap and cut-off files; the atomic status file; sd_notify."""

from __future__ import annotations

import json
import os
import socket

import pytest

from pbvs_companion.daemon.recorder import FLUSH_EVERY_BYTES, Recorder, read_records, to_message
from pbvs_companion.daemon.sdnotify import SystemdNotifier
from pbvs_companion.daemon.status import write_status_atomically
from pbvs_companion.messages import Detection, Fix, ImuSample


def test_messages_round_trip_through_the_recorder(tmp_path):
    path = tmp_path / "r.pbvsrec"
    rec = Recorder(path, max_bytes=10_000_000, metadata={"config": "x"})
    imu = ImuSample(1, (0.1, 0.2, -9.8), (0.0, 0.01, 0.0), (30.0, 1.0, 20.0), 25.0)
    det = Detection(2, (960.5, 540.25), ((1.0, 2.0), (3.0, 4.0)), 7, 0.9, "aruco")
    fix = Fix(3, 7, 26.0, 119.0, 15.0, -3.0, 4.0, (0.1, 0.0, 0.0, 0.1), sigma_alt_m=0.2)
    for message in (imu, det, fix):
        rec.record(message)
    rec.event("transition", t_ns=4, state="TRACK")
    rec.close()
    records = list(read_records(path))
    assert records[0]["kind"] == "header"
    assert records[0]["config"] == "x"
    assert [to_message(r) for r in records[1:4]] == [imu, det, fix]
    assert records[4] == {"kind": "transition", "t_ns": 4, "state": "TRACK"}


def test_nan_is_recorded_as_null_and_read_back_as_nan(tmp_path):
    import math

    path = tmp_path / "r.pbvsrec"
    rec = Recorder(path, max_bytes=1_000_000)
    rec.record(Fix(3, None, 26.0, 119.0, 15.0, -3.0, 4.0, (0.1, 0.0, 0.0, 0.1)))
    rec.close()
    fix = to_message(list(read_records(path))[1])
    assert fix.landmark_id is None
    assert math.isnan(fix.sigma_alt_m)


def test_cap_stops_recording_and_says_so(tmp_path):
    path = tmp_path / "r.pbvsrec"
    rec = Recorder(path, max_bytes=100_000)
    for i in range(40000):
        rec.event("noise", t_ns=i, value=os.urandom(16).hex())  # about 2.4 MB of incompressible text
    rec.close()
    records = list(read_records(path))
    assert records[-1]["kind"] == "truncated"
    assert path.stat().st_size < 100_000 + FLUSH_EVERY_BYTES
    assert rec.truncated


def test_a_recording_cut_off_mid_write_reads_up_to_its_last_flush(tmp_path):
    path = tmp_path / "r.pbvsrec"
    rec = Recorder(path, max_bytes=10_000_000)
    for i in range(100):
        rec.event("sample", t_ns=i)
    rec.flush()
    data = path.read_bytes()
    rec.close()
    cut = tmp_path / "cut.pbvsrec"
    cut.write_bytes(data)  # as if the power went: no gzip trailer
    records = list(read_records(cut))
    assert [r["t_ns"] for r in records[1:]] == list(range(100))


def test_status_file_is_replaced_atomically_and_nan_becomes_null(tmp_path):
    path = tmp_path / "run" / "status.json"
    write_status_atomically(path, {"state": "TRACK", "horiz_accuracy_m": float("nan"), "fixes_sent": 3})
    assert json.loads(path.read_text()) == {"state": "TRACK", "horiz_accuracy_m": None, "fixes_sent": 3}
    write_status_atomically(path, {"state": "LOST"})
    assert json.loads(path.read_text()) == {"state": "LOST"}
    assert [p.name for p in path.parent.iterdir()] == ["status.json"]


def test_sd_notify_sends_datagrams_to_the_notify_socket(tmp_path):
    address = str(tmp_path / "notify")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(address)
    server.settimeout(2.0)
    try:
        notifier = SystemdNotifier(address)
        assert notifier.ready()
        assert notifier.status("tracking")
        assert server.recv(100) == b"READY=1"
        assert server.recv(100) == b"STATUS=tracking"
        notifier.close()
    finally:
        server.close()


def test_sd_notify_outside_systemd_is_a_no_op(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    notifier = SystemdNotifier()
    assert not notifier.enabled
    assert notifier.ready() is False


def test_sd_notify_survives_a_vanished_socket(tmp_path):
    notifier = SystemdNotifier(str(tmp_path / "gone"))
    assert notifier.watchdog() is False


@pytest.mark.parametrize("usec", ["4000000"])
def test_watchdog_interval_is_half_the_systemd_timeout(monkeypatch, usec):
    monkeypatch.setenv("WATCHDOG_USEC", usec)
    assert SystemdNotifier("").watchdog_interval_s == pytest.approx(2.0)

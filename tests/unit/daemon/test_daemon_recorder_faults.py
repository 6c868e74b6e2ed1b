"""The recorder never stands in the daemon's way: a full disk, an unwritable directory, a record
that cannot be serialised; and a recording that is not what the recorder writes is refused by line."""

from __future__ import annotations

import errno
import gzip
import json
import logging
import os
from pathlib import Path

import pytest

from pbvs_companion import clock
from pbvs_companion.daemon import recorder as recorder_module
from pbvs_companion.daemon.recorder import ReadState, Recorder, RecordError, iter_entries, read_records
from pbvs_companion.messages import ImuSample

NS = 1_000_000_000
IMU = ImuSample(0, (0.1, 0.2, -9.8), (0.0, 0.01, 0.0), (30.0, 1.0, 20.0), 25.0)


@pytest.fixture
def fake_clock():
    now = [1_000 * NS]
    clock.install(lambda: now[0])
    yield now
    clock.uninstall()


class FillingDisk:
    """A file whose writes fail with ENOSPC while ``full``, after writing part of the data, as a disk does."""

    def __init__(self, path: Path, mode: str) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(path, mode, buffering=0)  # noqa: SIM115 - the recorder closes it
        self.full = False

    def write(self, data) -> int:
        if self.full:
            self._file.write(bytes(data[: len(data) // 2]))  # a partial write, then the disk is full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._file.write(data)

    def __getattr__(self, name):
        return getattr(self._file, name)


def _feed(rec: Recorder, now: list[int], seconds: float, rate_hz: float = 200.0) -> None:
    for _ in range(int(seconds * rate_hz)):
        now[0] += int(NS / rate_hz)
        rec.record(ImuSample(now[0], IMU.accel_m_s2, IMU.gyro_rad_s, IMU.mag_ut, IMU.temperature_c))


def _warnings(caplog) -> list[str]:
    return [
        r.getMessage() for r in caplog.records if r.name == recorder_module.__name__ and r.levelno >= logging.WARNING
    ]


def test_a_full_disk_drops_and_counts_warns_once_a_minute_and_resumes_in_a_readable_file(tmp_path, fake_clock, caplog):
    disks: list[FillingDisk] = []

    def opener(path: Path, mode: str) -> FillingDisk:
        disks.append(FillingDisk(path, mode))
        return disks[-1]

    caplog.set_level(logging.WARNING)
    path = tmp_path / "flight.pbvsrec"
    rec = Recorder(path, max_bytes=100_000_000, metadata={"config": "x"}, opener=opener)
    _feed(rec, fake_clock, 10.0)
    before = rec.records
    disks[0].full = True
    _feed(rec, fake_clock, 150.0)  # two and a half minutes of a full disk at 200 Hz
    assert rec.dropped >= 150 * 200 - 300  # all of it, but for what was pending when it filled
    failing = _warnings(caplog)
    # 30000 samples, 150 failed flushes: three warnings, one a minute.
    assert 2 <= len(failing) <= 3, failing
    assert all("No space left" in w for w in failing)
    disks[0].full = False
    _feed(rec, fake_clock, 10.0)
    rec.close()
    assert any("writing" in w and "again" in w for w in _warnings(caplog)[len(failing) :])
    entries = list(iter_entries(path, state := ReadState()))
    assert not state.cut_off  # the half-written members were cut off the end again
    kinds = [e.record["kind"] for e in entries]
    assert kinds[0] == "header"
    assert kinds.count("gap") == 1
    gap = entries[kinds.index("gap")].record
    assert gap["dropped"] == rec.dropped
    assert state.dropped == rec.dropped
    assert before >= 10 * 200 - 300
    assert kinds[kinds.index("gap") + 1 :].count("ImuSample") >= 10 * 200 - 300  # recording resumed


def test_dev_full_never_raises_into_the_caller(tmp_path, fake_clock, caplog):
    caplog.set_level(logging.WARNING)
    path = tmp_path / "full.pbvsrec"
    path.symlink_to("/dev/full")  # the kernel's own ENOSPC on every write
    rec = Recorder(path, max_bytes=1_000_000)
    _feed(rec, fake_clock, 30.0)
    rec.frame(fake_clock[0], b"\xff\xd8" * 1000)
    rec.close()
    assert rec.dropped == 30 * 200 + 1
    assert rec.records == 0
    assert 1 <= len(_warnings(caplog)) <= 2


def test_an_unwritable_directory_is_retried_and_recording_starts_when_it_can(tmp_path, fake_clock, caplog):
    caplog.set_level(logging.WARNING)
    blocker = tmp_path / "var"
    blocker.write_text("a file where the record directory should be")
    path = blocker / "records" / "flight.pbvsrec"
    rec = Recorder(path, max_bytes=1_000_000, metadata={"config": "x"})  # the real opener: mkdir + open
    _feed(rec, fake_clock, 20.0)
    assert rec.dropped == 20 * 200
    assert len(_warnings(caplog)) == 1
    blocker.unlink()  # the operator fixes it
    _feed(rec, fake_clock, 10.0)
    rec.close()
    records = list(read_records(path))
    assert records[0]["kind"] == "header"
    assert records[0]["config"] == "x"
    assert records[1]["kind"] == "gap"
    assert records[1]["dropped"] >= 20 * 200
    assert sum(r["kind"] == "ImuSample" for r in records) >= 10 * 200 - 5 * 200  # within a reopen interval


def test_a_record_that_cannot_be_serialised_is_dropped_not_raised(tmp_path, fake_clock, caplog):
    class Unprintable:
        def __str__(self) -> str:
            raise RuntimeError("no")

    caplog.set_level(logging.WARNING)
    rec = Recorder(tmp_path / "r.pbvsrec", max_bytes=1_000_000)
    for _ in range(1000):
        rec.event("odd", value=Unprintable())
    rec.record("not a message")
    rec.close()
    assert rec.dropped == 1001
    assert len(_warnings(caplog)) == 1  # once, with its traceback
    assert any(r.exc_info for r in caplog.records if r.name == recorder_module.__name__)


def _recording(path: Path, *records: dict, header: dict | None = None) -> Path:
    head = header or {"kind": "header", "format": "pbvs-record", "version": 1, "wall_ns": 1_780_000_000 * NS}
    with gzip.open(path, "wt", encoding="utf-8") as out:
        for record in (head, *records):
            out.write((record if isinstance(record, str) else json.dumps(record)) + "\n")
    return path


IMU_RECORD = {"kind": "ImuSample", "t_ns": 100, "accel_m_s2": [0, 0, 9.8], "gyro_rad_s": [0, 0, 0], "mag_ut": [1, 2, 3]}


@pytest.mark.parametrize(
    ("records", "needle"),
    [
        ([{**IMU_RECORD, "temperature_c": 20.0, "t_ns": "abc"}], ":2: ImuSample.t_ns: expected a monotonic time"),
        ([IMU_RECORD], ":2: ImuSample.temperature_c: missing"),
        (
            [{**IMU_RECORD, "temperature_c": 20.0, "gyro_rad_s": [1, 2]}],
            ":2: ImuSample.gyro_rad_s: expected a list of 3",
        ),
        ([{**IMU_RECORD, "temperature_c": "warm"}], ":2: ImuSample.temperature_c: expected a number"),
        ([{**IMU_RECORD, "temperature_c": True}], ":2: ImuSample.temperature_c: expected a number"),
        (['{"kind": "BaroSample", "t_ns": 1, "pressure_pa": Infinity, "temperature_c": 20}'], ":2: not a JSON record"),
        (
            [
                {
                    "kind": "GnssReport",
                    "t_ns": 5,
                    "fix_type": 3,
                    "hdop": 1,
                    "h_acc_m": 1,
                    "satellites": 9,
                    "lat_deg": -260.0,
                    "lon_deg": 1.0,
                    "alt_m": 1.0,
                }
            ],
            ":2: GnssReport.lat_deg: -260 is outside [-90, 90]",
        ),
        (
            [{"kind": "status", "t_ns": 100 * NS}, {"kind": "status", "t_ns": 50 * NS}],
            ":3: status.t_ns runs 50 s backwards",
        ),
        ([{"kind": "fc_tx", "t_ns": 1_000_000, "estimate_t_ns": 999_999_450_300_000_000}], ":2: fc_tx.estimate_t_ns"),
        ([{"kind": "transition", "t_ns": 1, "engaged": "yes"}], ":2: transition.engaged: expected true or false"),
        ([["not", "an", "object"]], ":2: not a JSON object"),
        ([{"t_ns": 1}], ":2: a record without a kind"),
    ],
)
def test_a_recording_that_is_not_what_the_recorder_writes_names_its_line(tmp_path, records, needle):
    path = _recording(tmp_path / "bad.pbvsrec", *records)
    with pytest.raises(RecordError) as info:
        list(iter_entries(path))
    assert needle in str(info.value)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(
    ("header", "needle"),
    [
        ({"kind": "header", "format": "pbvs-record", "version": 1, "wall_ns": "x"}, "header.wall_ns"),
        ({"kind": "header", "format": "pbvs-record", "version": 1, "wall_ns": 10**30}, "header.wall_ns"),
        ({"kind": "header", "format": "pbvs-record", "version": -1}, "format version -1"),
        ({"kind": "header", "format": "pbvs-record", "version": 1, "config": 5}, "header.config"),
        ({"kind": "x"}, "not a pbvs-companion recording"),
    ],
)
def test_a_bad_header_is_refused(tmp_path, header, needle):
    path = _recording(tmp_path / "bad.pbvsrec", header=header)
    with pytest.raises(RecordError, match=needle):
        list(iter_entries(path))


def test_an_endless_line_is_refused_without_reading_it_whole(tmp_path, monkeypatch):
    monkeypatch.setattr(recorder_module, "MAX_LINE_CHARS", 1000)
    path = _recording(tmp_path / "long.pbvsrec", "x" * 5000)
    with pytest.raises(RecordError, match=":2: a line longer than 1000"):
        list(iter_entries(path))

"""Typed events: each is recorded under its kind with the keys replay reads; the null recorder takes all."""

from __future__ import annotations

import dataclasses

import pytest

from pbvs_companion import events
from pbvs_companion.daemon.recorder import NullRecorder, ReadState, Recorder, check_record, read_records
from pbvs_companion.estimation.position_filter import Outcome
from pbvs_companion.messages import Fix, PositionEstimate

_FIX = Fix(3_000, 7, 26.0, 119.0, 15.0, -3.0, 4.0, (0.1, 0.0, 0.0, 0.1))
_ESTIMATE = PositionEstimate(3_000, 26.0, 119.0, 15.0, (1.0, 0.0, 0.0), (0.1, 0.0, 0.0, 0.1), 0.2, 0.1, 0, True)


def test_each_event_is_recorded_under_its_kind_with_the_keys_of_the_recording_format(tmp_path):
    path = tmp_path / "r.pbvsrec"
    rec = Recorder(path, max_bytes=1_000_000)
    sent = [
        events.DaemonState(1_000, "starting"),
        events.Transition(2_000, True, "HDOP 12.3"),
        events.ModeSwitch(2_500, "SEARCH", "TRACK"),
        events.StatusChange(2_600, {"state": "TRACK", "fc_link": "up"}),
        events.FrameProcessed(2_900, 41, 2, 1),
        events.FixFiltered(_FIX, Outcome.ACCEPTED),
        events.FcSent(3_100, _ESTIMATE, "gps_input"),
        events.TruthSample(3_200, -3.0, 4.0, -5.0, 0.5, None),  # type: ignore[arg-type]
    ]
    for event in sent:
        rec.record(event)
    rec.close()
    records = list(read_records(path))[1:]
    assert records == [
        {"kind": "daemon", "t_ns": 1_000, "state": "starting"},
        {"kind": "transition", "t_ns": 2_000, "engaged": True, "reason": "HDOP 12.3"},
        {"kind": "mode", "t_ns": 2_500, "previous": "SEARCH", "mode": "TRACK"},
        {"kind": "status", "t_ns": 2_600, "state": "TRACK", "fc_link": "up"},
        {"kind": "frame_result", "t_ns": 2_900, "seq": 41, "detections": 2},
        {"kind": "filter", "t_ns": 3_000, "outcome": "ACCEPTED"},
        {"kind": "fc_tx", "t_ns": 3_100, "estimate_t_ns": 3_000, "mode": "gps_input"},
        {
            "kind": "truth",
            "t_ns": 3_200,
            "north_m": -3.0,
            "east_m": 4.0,
            "down_m": -5.0,
            "vel_north_m_s": 0.5,
            "vel_east_m_s": None,
        },
    ]
    state = ReadState()
    assert all(check_record(r, state) is None for r in records)  # events, not messages


def test_events_are_frozen():
    event = events.ModeSwitch(1, "SEARCH", "TRACK")
    with pytest.raises(dataclasses.FrozenInstanceError):
        event.mode = "SEARCH"  # type: ignore[misc]


def test_the_null_recorder_takes_every_record_and_writes_nothing(tmp_path):
    null = NullRecorder()
    null.record(_FIX)
    null.record(events.FcSent(3_100, _ESTIMATE, "gps_input"))
    null.event("anything", t_ns=1)
    null.frame(1, b"\xff\xd8")
    null.flush()
    null.close()
    assert null.dropped == 0
    assert not null.recording
    assert Recorder(tmp_path / "r.pbvsrec", max_bytes=1_000).recording
    assert list(tmp_path.iterdir()) == [tmp_path / "r.pbvsrec"]

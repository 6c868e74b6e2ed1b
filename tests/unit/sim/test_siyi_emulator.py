"""The SIYI emulator's device core with time passed in: replies, the stream, the plant's signs, faults."""

from __future__ import annotations

import itertools
import math

import pytest

from pbvs_companion.gimbal import siyi
from pbvs_companion.sim.siyi_emulator import SiyiEmulatorCore

S = 1_000_000_000


def _replies(core: SiyiEmulatorCore, *messages: siyi.Message, now_ns: int = 0) -> list[siyi.Event]:
    enc = siyi.Encoder()
    return siyi.Decoder().feed(core.receive(b"".join(enc.encode(m) for m in messages), now_ns))


def test_answers_identification_and_attitude() -> None:
    core = SiyiEmulatorCore(start_ns=0, hardware_id=b"6B0000000000")
    out = _replies(core, siyi.RequestHardwareId(), siyi.RequestFirmwareVersion(), siyi.RequestAttitude())
    assert out[0] == siyi.HardwareId(b"6B0000000000")
    assert isinstance(out[1], siyi.FirmwareVersion)
    assert out[2] == siyi.Attitude(0.0, -45.0, 0.0, 0.0, 0.0, 0.0)


def test_rotation_turns_the_plant_right_and_up_and_siyi_reports_yaw_left_positive() -> None:
    core = SiyiEmulatorCore(start_ns=0, tau_s=0.0)
    assert _replies(core, siyi.Rotate(50, 20)) == [siyi.RotateAck(True)]
    (att,) = _replies(core, siyi.RequestAttitude(), now_ns=S)
    assert isinstance(att, siyi.Attitude)
    # 50 % of 90 deg/s for 1 s: the joint turned 45 deg right, which SIYI reports as yaw -45.
    assert att.yaw_deg == pytest.approx(-45.0, abs=0.1)
    assert att.pitch_deg == pytest.approx(-45.0 + 18.0, abs=0.1)
    assert att.yaw_rate_deg_s == pytest.approx(-45.0, abs=0.1)
    # It keeps turning: the real gimbal has no command timeout.
    (att2,) = _replies(core, siyi.RequestAttitude(), now_ns=2 * S)
    assert isinstance(att2, siyi.Attitude)
    assert att2.yaw_deg == pytest.approx(-90.0, abs=0.1)


def test_stream_at_the_asked_rate_and_off() -> None:
    core = SiyiEmulatorCore(start_ns=0)
    assert _replies(core, siyi.RequestStream(siyi.StreamType.ATTITUDE, 5)) == [siyi.StreamAck(1)]
    frames = siyi.Decoder().feed(core.advance(S - 1))
    assert len(frames) == 20
    assert all(isinstance(f, siyi.Attitude) for f in frames)
    _replies(core, siyi.RequestStream(siyi.StreamType.ATTITUDE, 0), now_ns=S)
    assert core.advance(3 * S) == b""


def test_a_model_without_the_stream_does_not_ack_it() -> None:
    core = SiyiEmulatorCore(start_ns=0, accepts_stream=False)
    assert _replies(core, siyi.RequestStream(siyi.StreamType.ATTITUDE, 6)) == []
    assert core.advance(S) == b""


@pytest.mark.parametrize("fault", ["silent", "garbage", "bad_crc"])
def test_faults_leave_no_valid_frame(fault: str) -> None:
    core = SiyiEmulatorCore(start_ns=0)
    core.fault = fault  # type: ignore[assignment]
    dec = siyi.Decoder()
    out = dec.feed(core.receive(b"".join(siyi.Encoder().encode(siyi.RequestAttitude()) for _ in range(50)), 0))
    assert [e for e in out if not isinstance(e, siyi.BadFrame)] == []
    if fault == "bad_crc":
        assert dec.counters.crc_errors == 50
    if fault == "garbage":
        assert dec.counters.garbage_bytes > 50 * 20


def test_vehicle_attitude_and_motion_mode_are_taken() -> None:
    core = SiyiEmulatorCore(start_ns=0)
    va = siyi.VehicleAttitude(7, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    assert _replies(core, va, siyi.SetPhotoFunction(siyi.PhotoFunction.LOCK_MODE)) == []
    assert core.last_vehicle_attitude is not None
    assert core.last_vehicle_attitude.time_boot_ms == 7
    assert core.motion_mode == siyi.PhotoFunction.LOCK_MODE


def test_real_time_catch_up_is_bounded() -> None:
    core = SiyiEmulatorCore(start_ns=0, max_catch_up_s=0.25)
    _replies(core, siyi.RequestStream(siyi.StreamType.ATTITUDE, 5))
    frames = siyi.Decoder().feed(core.advance(10 * S))  # a 10 s host stall
    assert 5 <= len(frames) <= 7


def test_the_plant_read_back_at_an_instant_it_has_passed_is_the_plant_then() -> None:
    # The simulator's camera asks for its pose at the exposure, after a stream or a command may
    # have stepped the plant on: it once got the later pose, the gimbal 1-11 ms ahead of the stamp.
    core = SiyiEmulatorCore(start_ns=0, tau_s=0.0)
    _replies(core, siyi.Rotate(50, 0))  # 45 deg/s right
    core.advance(S)
    (yaw_then, _, _), (rate_then, _, _) = core.plant_at(S // 2)
    assert yaw_then == pytest.approx(math.radians(22.5), abs=1e-6)
    assert rate_then == pytest.approx(math.radians(45.0), abs=1e-6)
    (yaw_now, _, _), _ = core.plant_at(S)
    assert yaw_now == pytest.approx(math.radians(45.0), abs=1e-6)


def test_a_late_stream_frame_carries_the_plant_at_its_own_instant() -> None:
    # A stream read late, after a request stepped the plant on, once reported the newer plant in
    # every frame of the burst, each stamped by the host a period after the last.
    core = SiyiEmulatorCore(start_ns=0, tau_s=0.0)
    _replies(core, siyi.Rotate(50, 0), siyi.RequestStream(siyi.StreamType.ATTITUDE, 5))  # 45 deg/s, 20 Hz
    _replies(core, siyi.RequestAttitude(), now_ns=S // 2)  # the plant is at 0.5 s now
    frames = siyi.Decoder().feed(core.advance(S // 2))
    yaws = [-f.yaw_deg for f in frames if isinstance(f, siyi.Attitude)]
    assert len(yaws) >= 10
    assert yaws[0] < 1.0
    assert all(b > a for a, b in itertools.pairwise(yaws))

"""Boundary validation of the MAVLink messages the daemon consumes (fc/inbound.py)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pbvs_companion.fc.codec import MavCodec, mavlink2
from pbvs_companion.fc.inbound import RESYNC_FRAMES, InboundValidator, field_reason


def _decoded(msg):
    """The message as the link sees it: packed by an FC and parsed back (float32 fields and all)."""
    out = MavCodec(255, 0).feed(MavCodec(1, 1).encode(msg))
    assert len(out) == 1
    return out[0]


def _attitude(t_ms=1000, roll=0.1, pitch=-0.2, yaw=3.0, rate=0.5):
    return _decoded(mavlink2.MAVLink_attitude_message(t_ms, roll, pitch, yaw, rate, -rate, rate))


def _gps(lat_deg=-35.36, lon_deg=149.16, alt_m=584.0, fix=3, t_us=10**6):
    return _decoded(
        mavlink2.MAVLink_gps_raw_int_message(
            t_us, fix, round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000), 80, 65535, 0, 0, 14
        )
    )


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", ["roll", "pitch", "yaw", "rate"])
def test_non_finite_attitude_is_refused(field, bad):
    msg = _attitude(**{field: bad})
    reason = field_reason(msg)
    assert reason is not None
    assert reason.startswith("ATTITUDE.")
    assert reason.endswith("non-finite")


def test_attitude_out_of_range_is_refused_and_a_real_one_passes():
    assert field_reason(_attitude()) is None
    assert field_reason(_attitude(roll=math.pi)) is None  # float32 pi rounds above pi
    assert field_reason(_attitude(pitch=2.0)) == "ATTITUDE.pitch: out of range"
    assert field_reason(_attitude(rate=1e6)) == "ATTITUDE.rollspeed: out of range"


def test_impossible_gnss_fixes_are_refused():
    assert field_reason(_gps()) is None
    assert field_reason(_gps(lat_deg=90.00001)) == "GPS_RAW_INT.lat: out of range"
    assert field_reason(_gps(alt_m=2_000_000.0)) == "GPS_RAW_INT.alt: out of range"
    assert field_reason(_gps(lat_deg=0.0, lon_deg=0.0)) == "GPS_RAW_INT.lat: fix at 0/0"
    assert field_reason(_gps(lat_deg=0.0, lon_deg=0.0, fix=0)) is None  # no fix: 0/0 is "unknown"
    assert field_reason(_gps(fix=200)) == "GPS_RAW_INT.fix_type: out of range"


def test_system_time_range():
    ok = _decoded(mavlink2.MAVLink_system_time_message(1_767_225_600_000_000, 5))
    unknown = _decoded(mavlink2.MAVLink_system_time_message(0, 5))
    end_of_time = _decoded(mavlink2.MAVLink_system_time_message(2**64 - 1, 5))
    assert field_reason(ok) is None
    assert field_reason(unknown) is None
    assert field_reason(end_of_time) == "SYSTEM_TIME.time_unix_usec: out of range"


def test_velocity_beyond_any_uav_is_refused():
    args = (1, -353_632_610, 1_491_652_300, 584_000, 0)
    fast = _decoded(mavlink2.MAVLink_global_position_int_message(*args, 32000, 0, 0, 0))
    slow = _decoded(mavlink2.MAVLink_global_position_int_message(*args, 1500, -300, 20, 0))
    assert field_reason(fast) == "GLOBAL_POSITION_INT.vx: out of range"
    assert field_reason(slow) is None


def test_a_replayed_sample_is_refused_and_a_reboot_resyncs():
    v = InboundValidator()
    assert v.check(_attitude(t_ms=5000)) is None
    assert v.check(_attitude(t_ms=5020)) is None
    assert v.check(_attitude(t_ms=4000)) == "ATTITUDE.time_boot_ms: out of order"  # a replay
    assert v.check(_attitude(t_ms=5040)) is None
    # The FC rebooted: its boot clock restarts; after RESYNC_FRAMES advancing frames it is believed.
    reasons = [v.check(_attitude(t_ms=100 + 20 * i)) for i in range(RESYNC_FRAMES + 2)]
    assert reasons[: RESYNC_FRAMES - 1] == ["ATTITUDE.time_boot_ms: out of order"] * (RESYNC_FRAMES - 1)
    assert reasons[RESYNC_FRAMES - 1 :] == [None] * 3


def test_time_boot_ms_wraps():
    v = InboundValidator()
    assert v.check(_attitude(t_ms=2**32 - 10)) is None
    assert v.check(_attitude(t_ms=10)) is None


@given(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.floats(allow_nan=True, allow_infinity=True, width=32),
)
def test_whatever_passes_is_finite_and_in_range(roll, pitch, yaw):
    msg = _attitude(roll=roll, pitch=pitch, yaw=yaw)
    if field_reason(msg) is None:
        assert all(math.isfinite(x) for x in (msg.roll, msg.pitch, msg.yaw))
        assert abs(msg.pitch) <= math.pi / 2 + 1e-3

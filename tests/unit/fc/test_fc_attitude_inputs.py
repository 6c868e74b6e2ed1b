"""The joints_fc inputs from the FC: ATTITUDE_QUATERNION and SCALED_PRESSURE, checked, decoded, stamped."""

from __future__ import annotations

import itertools
import math

import pytest

from pbvs_companion.config.fc import FcConfig
from pbvs_companion.fc.codec import MavCodec, mavlink2
from pbvs_companion.fc.inbound import field_reason
from pbvs_companion.fc.link import FcLink
from pbvs_companion.messages import BaroSample, VehicleQuaternion

_FC = MavCodec(1, 1)


def _heartbeat() -> bytes:
    return _FC.encode(
        mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3
        )
    )


def _quaternion(t_ms: int, q=(1.0, 0.0, 0.0, 0.0)) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_attitude_quaternion_message(t_ms, *q, 0.1, -0.2, 0.3, [0.0, 0.0, 0.0, 0.0])


def _pressure(t_ms: int, hpa: float = 1013.25) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_scaled_pressure_message(t_ms, hpa, 0.0, 2150, 0)


def _decoded(msg):
    return MavCodec(255, 0).feed(MavCodec(1, 1).encode(msg))[0]


class _Clock:
    def __init__(self) -> None:
        self.t_ns = 10**12

    def __call__(self) -> int:
        return self.t_ns


def _link() -> tuple[FcLink, list, _Clock]:
    clock = _Clock()
    got: list = []
    link = FcLink(
        FcConfig.model_validate({"endpoint": "udpout:127.0.0.1:9"}), on_vehicle_sample=got.append, clock_ns=clock
    )
    link._on_bytes(_heartbeat())
    return link, got, clock


def test_the_streams_are_asked_for_only_by_a_joints_fc_link_and_at_the_rates_needed() -> None:
    plain = FcLink(FcConfig.model_validate({"endpoint": "udpout:127.0.0.1:9"}))
    assert "ATTITUDE_QUATERNION" not in {name for name, _, _ in plain._stream_table()}
    link, _, _ = _link()
    rates = {name: hz for name, _, hz in link._stream_table()}
    assert rates["ATTITUDE_QUATERNION"] >= 50.0
    assert rates["SCALED_PRESSURE"] >= 10.0
    with pytest.raises(ValueError, match="attitude_quaternion_hz"):
        FcConfig.model_validate({"streams": {"attitude_quaternion_hz": 20.0}})


def test_quaternion_and_pressure_are_decoded_and_stamped_on_the_host_clock_by_boot_time() -> None:
    link, got, clock = _link()
    half = math.sqrt(0.5)
    for i in range(20):
        clock.t_ns = 10**12 + i * 20_000_000 + (3_000_000 if i % 2 else 0)  # jittered arrival
        link._on_bytes(_FC.encode(_quaternion(5000 + 20 * i, (half, 0.0, 0.0, half))))
    link._on_bytes(_FC.encode(_pressure(5000 + 20 * 19)))
    quats = [m for m in got if isinstance(m, VehicleQuaternion)]
    assert len(quats) == 20
    assert quats[0].q_nb == pytest.approx((half, 0.0, 0.0, half), abs=1e-6)
    assert quats[0].rate_rad_s == pytest.approx((0.1, -0.2, 0.3), abs=1e-6)
    # The least-delay fit: the samples are 20 ms apart on the FC's clock whatever their arrival jitter.
    steps = [b.t_ns - a.t_ns for a, b in itertools.pairwise(quats[5:])]
    assert all(abs(s - 20_000_000) <= 10_000 for s in steps)
    baro = [m for m in got if isinstance(m, BaroSample)]
    assert len(baro) == 1
    assert baro[0].pressure_pa == pytest.approx(101325.0, abs=0.01)
    assert baro[0].temperature_c == pytest.approx(21.5)
    assert baro[0].t_ns == quats[-1].t_ns  # one boot clock for both streams


def test_compass_variance_rides_on_the_attitude() -> None:
    link, got, _ = _link()
    report = mavlink2.MAVLink_ekf_status_report_message(0x1FF, 0.1, 0.1, 0.1, 0.9, 0.0, 0.0)
    link._on_bytes(_FC.encode(report))
    link._on_bytes(_FC.encode(_quaternion(100)))
    assert got[-1].compass_variance == pytest.approx(0.9)


@pytest.mark.parametrize(
    ("msg", "reason"),
    [
        (_quaternion(1, (0.9, 0.0, 0.0, 0.0)), "ATTITUDE_QUATERNION.q: not a unit quaternion"),
        (_quaternion(1, (math.nan, 0.0, 0.0, 0.0)), "ATTITUDE_QUATERNION.q1: non-finite"),
        (_pressure(1, 250.0), "SCALED_PRESSURE.press_abs: out of range"),
        (_pressure(1, 1250.0), "SCALED_PRESSURE.press_abs: out of range"),
        (_pressure(1, math.inf), "SCALED_PRESSURE.press_abs: non-finite"),
    ],
)
def test_impossible_samples_are_refused_at_the_boundary(msg, reason) -> None:
    assert field_reason(_decoded(msg)) == reason
    link, got, _ = _link()
    link._on_bytes(_FC.encode(msg))
    assert got == []
    assert link.health().rx_refused == ((reason, 1),)


def test_a_stream_that_steps_back_in_time_is_refused() -> None:
    link, got, _ = _link()
    link._on_bytes(_FC.encode(_quaternion(2000)))
    link._on_bytes(_FC.encode(_quaternion(1000)))
    assert len(got) == 1
    assert dict(link.health().rx_refused) == {"ATTITUDE_QUATERNION.time_boot_ms: out of order": 1}

"""The SIYI backend without a peer: its URL forms and errors, the attitude's stamps and signs."""

from __future__ import annotations

import math

import pytest

from pbvs_companion.config.gimbal import SiyiConfig
from pbvs_companion.errors import InputError
from pbvs_companion.gimbal import siyi
from pbvs_companion.gimbal.siyi_link import GIMBAL_DELAY_NS, SiyiEndpoint, SiyiGimbal, _Session, parse_url
from pbvs_companion.messages import GimbalAttitude, RateCommand


def test_the_shipped_default_is_the_gimbals_factory_address() -> None:
    assert parse_url(SiyiConfig().url) == SiyiEndpoint("udp", host="192.168.144.25", port=37260)


def test_forms() -> None:
    assert parse_url("udp://10.0.0.7") == SiyiEndpoint("udp", host="10.0.0.7", port=37260)
    assert parse_url("serial:///dev/ttyUSB0?baud=115200") == SiyiEndpoint("serial", path="/dev/ttyUSB0", baud=115200)
    assert parse_url("serial:///dev/ttyAMA1") == SiyiEndpoint("serial", path="/dev/ttyAMA1", baud=115200)


@pytest.mark.parametrize(
    ("url", "says"),
    [
        ("tcp://192.168.144.25:37260", "expected udp://"),
        ("udp://:37260", "no host"),
        ("udp://host:99999", "port"),
        ("serial://?baud=115200", "no device"),
        ("serial:///dev/ttyUSB0?baud=fast", "baud is not a number"),
        ("serial:///dev/ttyUSB0?baud=10", "outside"),
        ("serial:///dev/ttyUSB0?parity=N", "unknown option"),
    ],
)
def test_bad_urls_say_what_is_wrong(url: str, says: str) -> None:
    with pytest.raises(InputError, match=says):
        parse_url(url)
    with pytest.raises(InputError, match=says):
        SiyiGimbal(SiyiConfig(url=url))


def _stamps(url: str, arrivals_ns: list[int], *, streaming: bool = False) -> list[int]:
    now = [0]
    got: list[int] = []
    gimbal = SiyiGimbal(SiyiConfig(url=url), on_message=lambda m: got.append(m.t_ns), clock_ns=lambda: now[0])
    if streaming:
        gimbal._session = _Session(opened_ns=0, stream="on")
    frame = siyi.Encoder().encode(siyi.Attitude(10.0, -30.0, 1.0, 5.0, -2.0, 0.0))
    for t in arrivals_ns:
        now[0] = t
        gimbal._on_data(frame)  # the transport's callback, without a transport
    return got


def test_attitude_is_stamped_at_arrival_minus_wire_time_and_gimbal_delay() -> None:
    ms = 1_000_000
    assert _stamps("udp://127.0.0.1:1", [100 * ms]) == [100 * ms - GIMBAL_DELAY_NS]
    # 22 bytes of 10 bits at 115200 baud: 1.91 ms on the wire.
    (t,) = _stamps("serial:///dev/ttyS0?baud=115200", [100 * ms])
    assert 100 * ms - t == GIMBAL_DELAY_NS + 22 * 10 * 1_000_000_000 // 115200


def test_stamps_strictly_increase_even_when_frames_arrive_together() -> None:
    assert _stamps("udp://127.0.0.1:1", [5_000_000, 5_000_000, 4_999_000]) == [4_000_000, 4_000_001, 4_000_002]


def test_a_streamed_frame_read_late_is_stamped_when_the_gimbal_sent_it() -> None:
    # The 50 Hz stream (the default attitude_rate_hz): frames sent at 100, 120, 140, (160: lost), 180
    # ms; the host read the second 12 ms late (a busy loop) and the third 1 ms late.
    ms = 1_000_000
    arrivals = [100 * ms, 132 * ms, 141 * ms, 180 * ms]
    stamps = [t + GIMBAL_DELAY_NS for t in _stamps("udp://127.0.0.1:1", arrivals, streaming=True)]
    # One period on (and 1 % slack for the gimbal's clock) where the arrival is later; the arrival
    # where it is earlier.
    assert stamps == [100 * ms, 120 * ms + 200_000, 140 * ms + 400_000, 180 * ms]
    # Polled replies (no stream) are stamped at their arrival, whatever their spacing.
    assert [t + GIMBAL_DELAY_NS for t in _stamps("udp://127.0.0.1:1", arrivals)] == arrivals


def test_attitude_signs_in_the_projects_conventions() -> None:
    got: list[GimbalAttitude] = []
    gimbal = SiyiGimbal(SiyiConfig(url="udp://127.0.0.1:1"), on_message=got.append)
    gimbal._on_data(siyi.Encoder().encode(siyi.Attitude(10.0, -30.0, 1.5, 5.0, -2.0, 0.0)))
    (att,) = got
    # SIYI yaw +10 is 10 deg left of the nose: joint yaw -10 (right-positive).
    assert math.degrees(att.yaw_rad) == pytest.approx(-10.0)
    assert math.degrees(att.pitch_rad) == pytest.approx(-30.0)
    assert math.degrees(att.roll_rad) == pytest.approx(1.5)
    assert math.degrees(att.yaw_rate_rad_s or 0.0) == pytest.approx(-5.0)
    assert math.degrees(att.pitch_rate_rad_s or 0.0) == pytest.approx(-2.0)
    assert (att.tilt_frame, att.yaw_frame) == ("horizon", "vehicle")


def test_rate_commands_carry_their_rounding_so_the_mean_is_the_rate_asked() -> None:
    # 0.5 deg/s at 180 deg/s full scale is 0.28 of one 0x07 step: always 0 when rounded alone.
    sent: list[siyi.Rotate] = []
    gimbal = SiyiGimbal(SiyiConfig(url="udp://127.0.0.1:1", max_rate_deg_s=180.0))
    gimbal._write = lambda message: sent.append(message) or True  # type: ignore[method-assign]
    for _ in range(100):
        assert gimbal.send(RateCommand(math.radians(0.5), math.radians(-95.0)))
    assert sum(m.yaw for m in sent) == round(100 * 0.5 / 1.8)
    assert sum(m.pitch for m in sent) == round(100 * -95.0 / 1.8)
    assert {m.yaw for m in sent} == {0, 1}
    # A stop is a stop, and the next small rate starts afresh; saturated stays in range.
    gimbal.send(RateCommand(0.0, math.radians(500.0)))
    assert (sent[-1].yaw, sent[-1].pitch) == (0, 100)
    gimbal.send(RateCommand(math.radians(0.5), math.radians(-500.0)))
    assert (sent[-1].yaw, sent[-1].pitch) == (0, -100)


def test_angles_are_refined_within_their_tenth_of_a_degree_by_the_reported_rates() -> None:
    now = [0]
    got: list[GimbalAttitude] = []
    gimbal = SiyiGimbal(SiyiConfig(url="udp://127.0.0.1:1"), on_message=got.append, clock_ns=lambda: now[0])
    encoder = siyi.Encoder()

    def frame(t_ms: int, pitch_deg: float, pitch_rate_deg_s: float) -> float:
        now[0] = t_ms * 1_000_000
        gimbal._on_data(encoder.encode(siyi.Attitude(0.0, pitch_deg, 0.0, 0.0, pitch_rate_deg_s, 0.0)))
        return math.degrees(got[-1].pitch_rad)

    assert frame(100, -30.0, 0.0) == pytest.approx(-30.0)
    # Starting to turn up, 0 then 1 deg/s: the mean rate, 0.01 deg in 20 ms; then at 1 deg/s 0.02 deg
    # a frame, inside each 0.1-deg step the gimbal rounds to.
    assert frame(120, -30.0, 1.0) == pytest.approx(-29.99)
    assert frame(140, -30.0, 1.0) == pytest.approx(-29.97)
    assert frame(160, -29.9, 1.0) == pytest.approx(-29.95)
    # Still, drifting across a step's edge: to the edge, not a whole step on.
    assert frame(180, -29.8, 0.0) == pytest.approx(-29.85)
    # After a gap the reported angle again.
    assert frame(900, -29.8, 0.0) == pytest.approx(-29.8)


def test_a_braking_gimbals_turn_between_frames_is_its_mean_rate_not_its_newest() -> None:
    now = [0]
    got: list[GimbalAttitude] = []
    gimbal = SiyiGimbal(SiyiConfig(url="udp://127.0.0.1:1"), on_message=got.append, clock_ns=lambda: now[0])
    encoder = siyi.Encoder()
    # A plant braking evenly from 40 to 0 deg/s over 100 ms, sampled every 20 ms (the stream at
    # 50 Hz) and rounded to SIYI's 0.1 deg: the turn by the mean rates is the true one.
    true_deg = []
    for k in range(6):
        t_s = 0.02 * k
        rate = 40.0 - 400.0 * t_s
        angle = 10.0 + 40.0 * t_s - 200.0 * t_s**2
        true_deg.append(angle)
        now[0] = 100_000_000 + round(t_s * 1e9)
        gimbal._on_data(encoder.encode(siyi.Attitude(0.0, round(angle, 1), 0.0, 0.0, rate, 0.0)))
    refined = [math.degrees(a.pitch_rad) for a in got]
    assert max(abs(r - t) for r, t in zip(refined, true_deg, strict=True)) < 0.01

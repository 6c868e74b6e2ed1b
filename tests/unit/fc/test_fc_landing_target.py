"""LANDING_TARGET as ArduPilot's precision landing reads it (PLND_TYPE = 1): body FRD, position and angles agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbvs_companion.fc.codec import MavCodec
from pbvs_companion.fc.landing_target import (
    MAV_FRAME_BODY_FRD,
    BodyTarget,
    LandingTargetSender,
    attitude_at,
    landing_target,
    target_from_fix,
    target_in_body,
)
from pbvs_companion.model.rotation import body_to_ned, camera_to_ned


def test_a_target_seen_by_the_gimbal_camera_is_placed_in_the_body_frame() -> None:
    target_ned = np.array([1.5, -0.8, 0.0])  # on the ground, from below the vehicle's origin
    vehicle_ned = np.array([0.0, 0.0, -10.0])
    lever = (0.10, 0.0, 0.08)
    R_nb = body_to_ned(0.05, -0.03, math.radians(70.0))
    camera_ned = vehicle_ned + R_nb @ np.array(lever)
    to_target = target_ned - camera_ned
    R_nc = camera_to_ned(0.02, 0.3, math.radians(40.0))  # the gimbal looks off to one side
    ray_cam = R_nc.T @ to_target * 0.37  # a ray's length does not matter
    got = target_in_body(5, ray_cam, R_nc, R_nb, float(-camera_ned[2]), lever)
    assert got is not None
    expected = R_nb.T @ (target_ned - vehicle_ned)
    assert (got.forward_m, got.right_m, got.down_m) == pytest.approx(tuple(expected), abs=1e-9)


def test_the_angles_give_the_direction_arducopter_computes_from_them() -> None:
    target = BodyTarget(0, 1.2, -0.7, 9.0)
    msg = landing_target(target, 123_456)
    assert msg is not None
    assert msg.frame == MAV_FRAME_BODY_FRD
    assert msg.position_valid == 1
    # AC_PrecLand_MAVLink: Vector3f{-tanf(angle_y), tanf(angle_x), 1.0f}, the target's direction.
    los = np.array([-math.tan(msg.angle_y), math.tan(msg.angle_x), 1.0])
    assert los / np.linalg.norm(los) == pytest.approx(np.array([1.2, -0.7, 9.0]) / target.distance_m)
    assert msg.distance == pytest.approx(target.distance_m)


def test_it_survives_the_wire() -> None:
    msg = landing_target(BodyTarget(0, 0.5, 0.25, 4.0), 987_654_321)
    assert msg is not None
    sender, receiver = MavCodec(1, 191), MavCodec(255, 0)
    (got,) = [m for m in receiver.feed(sender.encode(msg)) if m.get_type() == "LANDING_TARGET"]
    assert (got.x, got.y, got.z, got.time_usec) == pytest.approx((0.5, 0.25, 4.0, 987_654_321))
    assert got.position_valid == 1


def test_nothing_for_a_target_not_below() -> None:
    assert landing_target(BodyTarget(0, 3.0, 0.0, -1.0), 0) is None
    R = camera_to_ned(0.0, math.radians(120.0), 0.0)
    assert target_in_body(0, np.array([0.0, 0.0, 1.0]), R, np.eye(3), 10.0) is None


def test_a_fix_gives_the_same_body_vector_as_the_camera_ray() -> None:
    """The daemon sends the accepted fix's geometry: the camera ray met with the plane, lever arm removed."""
    from pbvs_companion.messages import Fix

    lever = (0.10, 0.0, 0.08)
    R_nb = body_to_ned(0.04, -0.02, math.radians(-30.0))
    vehicle_from_pad = np.array([1.2, -0.9, -9.5])  # north, east, down of the body origin from the pad
    camera_ned = vehicle_from_pad + R_nb @ np.array(lever)
    R_nc = camera_to_ned(0.0, 0.12, math.radians(140.0))
    by_ray = target_in_body(7, R_nc.T @ -camera_ned, R_nc, R_nb, float(-camera_ned[2]), lever)
    pad_alt_m = 10.0
    fix = Fix(7, 0, 0.0, 0.0, pad_alt_m + 9.5, 1.2, -0.9, (0.01, 0.0, 0.0, 0.01))
    by_fix = target_from_fix(fix, pad_alt_m, R_nb)
    assert by_ray is not None
    assert (by_fix.forward_m, by_fix.right_m, by_fix.down_m) == pytest.approx(
        (by_ray.forward_m, by_ray.right_m, by_ray.down_m), abs=1e-9
    )
    # Given 80 ms later, the vehicle 0.1 m further north and yawed to north: the pad 0.1 m nearer behind.
    later = target_from_fix(fix, pad_alt_m, np.eye(3), t_ns=87, moved_ned_m=(0.1, 0.0, 0.0))
    assert later.t_ns == 87
    assert (later.forward_m, later.right_m, later.down_m) == pytest.approx((-1.3, 0.9, 9.5))


def test_the_sender_keeps_its_rate_and_never_sends_a_stale_target() -> None:
    sender = LandingTargetSender(rate_hz=10.0, max_age_s=0.25)
    target = BodyTarget(1_000_000_000, 0.3, -0.2, 8.0)
    sent = []
    for k in range(30):  # fixes at 30 Hz, each 50 ms old at the send
        now = 1_050_000_000 + k * 33_333_333
        msg = sender.message(BodyTarget(now - 50_000_000, 0.3, -0.2, 8.0), now)
        if msg is not None:
            sent.append((now, msg))
    gaps = np.diff([t for t, _ in sent])
    assert len(sent) == 10
    assert gaps.min() >= 90_000_000
    assert all(msg.time_usec == (t - 50_000_000) // 1000 for t, msg in sent)  # stamped at the exposure
    assert sender.message(target, target.t_ns + 260_000_000) is None  # older than its cap
    assert sender.counters()["stale"] == 1
    assert sender.counters()["sent"] == len(sent)


def test_the_body_frame_is_the_one_at_the_exposure() -> None:
    from pbvs_companion.messages import VehicleAttitude

    history = [VehicleAttitude(0, 0.0, 0.1, math.radians(179.0)), VehicleAttitude(100, 0.2, 0.1, math.radians(-179.0))]
    mid = attitude_at(history, 25)
    assert mid is not None
    assert (mid.roll_rad, mid.pitch_rad) == pytest.approx((0.05, 0.1))
    assert math.degrees(mid.yaw_rad) == pytest.approx(179.5)  # the short way round, not through 0
    assert attitude_at(history, 100) == history[1]
    assert attitude_at(history, 101) is None  # not yet known: never the newest in its place
    assert attitude_at(history, 150, hold_ns=50) == history[1]  # but for one stream period
    assert attitude_at(history, 151, hold_ns=50) is None
    assert attitude_at(history, -1) is None
    assert attitude_at([], 5) is None

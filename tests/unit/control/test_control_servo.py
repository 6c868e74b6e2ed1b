"""Visual servo: Jacobians against the paper and finite differences, closed-loop targets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbvs_companion.config.control import ServoConfig
from pbvs_companion.control import pointing
from pbvs_companion.control.servo import (
    Motion,
    VisualServo,
    image_jacobian,
    paper_j_wc,
    translational_image_motion,
)
from pbvs_companion.gimbal.dynamics import GimbalDynamics
from pbvs_companion.messages import JointAngles, RateCommand
from pbvs_companion.model.rotation import camera_in_body
from pbvs_companion.sim.servo_runs import (
    DEFAULT_INTRINSICS,
    flyby,
    kicked_hover,
    pointing_joints,
    step_response,
    true_pixel,
)

K = DEFAULT_INTRINSICS


def test_jacobian_at_pitch_zero_is_the_papers_eq_18() -> None:
    e_u, e_v = 150.0, -80.0
    J = image_jacobian(e_u, e_v, K, JointAngles(0, 0.3, 0.0, 0.0))
    np.testing.assert_allclose(J, paper_j_wc(e_u, e_v, K.fx_px, K.fy_px), rtol=1e-12)


@pytest.mark.parametrize("offset", [(0.02, -0.01, 0.0), (-0.03, 0.02, 0.05), (0.01, 0.03, -0.1)])
@pytest.mark.parametrize("p_uav", [(-8.0, 3.0, -4.0), (2.0, -1.0, -12.0), (-15.0, -9.0, -3.0)])
def test_jacobian_matches_finite_differences_of_the_projection(
    offset: tuple[float, float, float], p_uav: tuple[float, float, float]
) -> None:
    p = np.array(p_uav)
    j = np.array(pointing_joints(p)) + np.array(offset)  # landmark off-centre, in view
    u, v = true_pixel(p, j, K)
    h = 1e-6
    J_num = np.zeros((2, 2))
    for k in range(2):
        jp, jm = j.copy(), j.copy()
        jp[k] += h
        jm[k] -= h
        J_num[:, k] = (np.array(true_pixel(p, jp, K)) - np.array(true_pixel(p, jm, K))) / (2 * h)
    J = image_jacobian(u - K.cx_px, v - K.cy_px, K, JointAngles(0, *j))
    np.testing.assert_allclose(J, J_num, rtol=1e-4, atol=1e-1)


def test_translational_motion_matches_finite_differences() -> None:
    joints = np.array([0.3, -0.5, 0.0])
    p = np.array([-6.0, -2.0, -3.5])
    vel = np.array([1.5, -0.7, 0.2])
    u, v = true_pixel(p, joints, K)
    f = translational_image_motion(u - K.cx_px, v - K.cy_px, K, camera_in_body(*joints), vel, -p[2])
    h = 1e-5
    num = (np.array(true_pixel(p + vel * h, joints, K)) - np.array(true_pixel(p - vel * h, joints, K))) / (2 * h)
    np.testing.assert_allclose(f, num, rtol=1e-5)


def test_latency_compensation_predicts_the_pixel_after_gimbal_motion() -> None:
    p = np.array([-10.0, 0.0, -3.5])
    j0 = np.array([0.05, -0.35, 0.0])
    j1 = np.array([0.01, -0.30, 0.0])
    servo = VisualServo(ServoConfig(), K)
    servo.on_detection(0, true_pixel(p, j0, K), JointAngles(0, *j0))
    out = servo.command(60_000_000, JointAngles(60_000_000, *j1), Motion())
    assert out is not None
    assert out.predicted
    u1, v1 = true_pixel(p, j1, K)
    assert out.error_px == pytest.approx((u1 - K.cx_px, v1 - K.cy_px), abs=1e-6)


def test_rate_and_slew_limits_hold() -> None:
    cfg = ServoConfig(max_rate_deg_s=90.0, max_accel_deg_s2=1000.0)
    servo = VisualServo(cfg, K)
    joints = JointAngles(0, 0.0, -0.3, 0.0)
    servo.on_detection(0, (1900.0, 1000.0), joints)
    rates = []
    for k in range(1, 30):
        out = servo.command(k * 10_000_000, joints, Motion())
        assert out is not None
        rates.append((out.command.yaw_rate_rad_s, out.command.pitch_rate_rad_s))
    arr = np.degrees(np.asarray(rates))
    assert np.all(np.abs(arr) <= 90.0 + 1e-9)
    assert np.all(np.abs(np.diff(arr, axis=0)) <= 1000.0 * 0.01 + 1e-9)
    assert np.max(np.abs(arr)) == pytest.approx(90.0)


def test_no_command_without_a_recent_detection() -> None:
    servo = VisualServo(ServoConfig(max_prediction_s=0.5), K)
    joints = JointAngles(0, 0.0, -0.3, 0.0)
    assert servo.command(0, joints) is None
    servo.on_detection(0, (1000.0, 500.0), joints)
    assert servo.command(400_000_000, joints) is not None
    assert servo.command(600_000_000, joints) is None


@pytest.mark.parametrize(("axis", "step_px"), [(0, 100.0), (1, -100.0)])
def test_step_settles_within_5px_in_quarter_second(axis: int, step_px: float) -> None:
    """Shared plant (tau 40 ms, 180 deg/s), 30 fps, 60 ms exposure-to-arrival latency."""
    run, metrics = step_response(step_px=step_px, axis=axis)
    assert abs(run.error_px[0, axis]) == pytest.approx(100.0, abs=0.5)
    assert metrics.settle_s <= 0.25
    assert metrics.overshoot_fraction <= 0.10


def test_flyby_at_2m_s_keeps_error_under_30px() -> None:
    run = flyby(speed_m_s=2.0, closest_m=10.0, height_m=3.5)
    err = np.hypot(run.error_px[:, 0], run.error_px[:, 1])
    assert err.max() <= 30.0
    # Without motion compensation the same pass is several times worse: f_v1 is doing the work.
    baseline = flyby(speed_m_s=2.0, closest_m=10.0, height_m=3.5, feed_motion=False)
    assert np.hypot(baseline.error_px[:, 0], baseline.error_px[:, 1]).max() > 2.0 * err.max()


def test_the_newest_joint_sample_is_moved_on_to_the_commands_instant() -> None:
    servo = VisualServo(ServoConfig(max_joint_extrapolation_s=0.05), K)
    ms = 1_000_000
    first = JointAngles(0, 3.13, -0.5, 0.0)
    held = servo.extrapolated_joints(5 * ms, first)  # one sample: no rate yet
    assert (held.t_ns, held.yaw_rad, held.pitch_rad) == (5 * ms, first.yaw_rad, first.pitch_rad)
    # 10 ms later yaw has crossed +pi (0.02 rad on), pitch 0.01 rad down: 2 and -1 rad/s.
    second = JointAngles(10 * ms, 3.15 - 2 * np.pi, -0.51, 0.0)
    now = servo.extrapolated_joints(30 * ms, second)
    assert now.t_ns == 30 * ms
    assert now.yaw_rad == pytest.approx(second.yaw_rad + 0.04)
    assert now.pitch_rad == pytest.approx(-0.53)
    capped = servo.extrapolated_joints(200 * ms, second)  # at most 50 ms on
    assert capped.yaw_rad == pytest.approx(second.yaw_rad + 0.1)
    stale = JointAngles(500 * ms, 0.0, -0.5, 0.0)  # after a 0.5 s gap the old rate means nothing
    assert servo.extrapolated_joints(520 * ms, stale).yaw_rad == pytest.approx(0.0)
    off = VisualServo(ServoConfig(max_joint_extrapolation_s=0.0), K)
    off.extrapolated_joints(0, first)
    assert off.extrapolated_joints(30 * ms, second) == second


@pytest.mark.parametrize("joint_delay_s", [0.01, 0.03])
def test_a_knocked_gimbal_settles_with_joint_samples_as_late_as_the_daemons(joint_delay_s: float) -> None:
    """servo-step on the law alone: joints at 100 Hz reaching the servo 10-30 ms late (the daemon's median
    and p90 under load). The latency compensation turned the image by stale joints: 13-50 % overshoot."""
    _, metrics = kicked_hover(joint_delay_s=joint_delay_s)
    assert metrics.settle_s <= 0.3
    assert metrics.overshoot_fraction <= 0.05
    _, stale = kicked_hover(joint_delay_s=joint_delay_s, config=ServoConfig(max_joint_extrapolation_s=0.0))
    assert stale.overshoot_fraction > 0.10


def test_the_joint_sample_is_moved_on_by_the_rates_commanded_through_the_gimbals_lag() -> None:
    # The servo in closed loop with the plant (tau 20 ms): a sample 40 ms old, moved on by what the
    # servo commanded since, is where the plant is, while it still brakes (the rate between the
    # two newest samples is stale then).
    servo = VisualServo(ServoConfig(gimbal_tau_s=0.02), K)
    plant = GimbalDynamics(tau_s=0.02)
    plant.set_angles((0.0, -0.5, 0.0))
    ms = 1_000_000
    servo.on_detection(0, (K.cx_px + 50.0, K.cy_px - 30.0), JointAngles(0, 0.0, -0.5, 0.0))
    samples = []
    for k in range(14):
        joints = JointAngles(k * 10 * ms, *(float(a) for a in plant.angles_rad))
        samples.append(joints)
        out = servo.command(joints.t_ns, joints)
        assert out is not None
        servo.note_sent(joints.t_ns, out.command)
        plant.step((out.command.yaw_rate_rad_s, out.command.pitch_rate_rad_s, 0.0), 0.010)
    moved = servo.extrapolated_joints(140 * ms, samples[10])  # the sample of 100 ms
    assert moved.yaw_rad == pytest.approx(plant.angles_rad[0], abs=1e-4)
    assert moved.pitch_rad == pytest.approx(plant.angles_rad[1], abs=1e-4)
    assert abs(samples[10].yaw_rad - plant.angles_rad[0]) > 1e-3  # the plant did turn meanwhile
    # An angle command sent: its motion is unknown, the samples' own rate takes over.
    servo.note_sent(140 * ms, None)
    assert servo.extrapolated_joints(150 * ms, samples[13]).yaw_rad != pytest.approx(plant.angles_rad[0], abs=1e-4)


_MS = 1_000_000


def test_the_joints_at_exposure_follow_the_commanded_turn_and_bound_what_the_commands_do_not_explain() -> None:
    servo = VisualServo(ServoConfig(), K)
    plant = GimbalDynamics(tau_s=ServoConfig().gimbal_tau_s)
    plant.set_angles((0.0, -0.5, 0.0))
    samples, truth = [], {}
    for k in range(300):  # 1 ms steps; the servo asks for 1 rad/s from 200 ms, a 50 Hz stream
        t_ns = k * _MS
        if k % 10 == 0:
            command = 1.0 if k >= 200 else 0.0
            servo.note_sent(t_ns, RateCommand(command, 0.0))
        if k % 20 == 0:
            samples.append(JointAngles(t_ns, *(float(a) for a in plant.angles_rad)))
        truth[t_ns] = float(plant.angles_rad[0])
        plant.step((command, 0.0, 0.0), 1e-3)
    # While the gimbal spins up, linear interpolation misses by its curvature; the commanded turn does not.
    t_exp = 233 * _MS
    joints, bound = servo.joints_at_exposure(samples, t_exp)
    assert joints.t_ns == t_exp
    assert joints.yaw_rad == pytest.approx(truth[t_exp], abs=1e-6)
    assert abs(pointing.joints_at(samples, t_exp).yaw_rad - truth[t_exp]) > 4e-4  # a pixel
    assert bound < 1e-6
    # A knock of 0.05 rad the commands do not explain, within 220-240 ms: anywhere in there.
    knocked = [
        JointAngles(j.t_ns, j.yaw_rad + (0.05 if j.t_ns >= 240 * _MS else 0.0), j.pitch_rad, 0.0) for j in samples
    ]
    _, bound = servo.joints_at_exposure(knocked, t_exp)
    assert bound == pytest.approx(0.05 * 0.65, rel=1e-3)  # 13 ms of the 20: the larger share is 0.65
    # Each neighbour interval alone is steady, but its other neighbour took the knock: half of it.
    _, before = servo.joints_at_exposure(knocked, 210 * _MS)
    assert before == pytest.approx(0.05 * 0.5 * 0.5, rel=1e-3)
    # The last interval, whose next sample is not in yet: the whole unexplained rest (here none).
    assert servo.joints_at_exposure(samples, 290 * _MS)[1] < 1e-6
    assert servo.joints_at_exposure(knocked[:14], 270 * _MS)[1] < 1e-6
    assert servo.joints_at_exposure(knocked[:13], 230 * _MS)[1] == pytest.approx(0.05 * 0.5, rel=1e-3)
    assert servo.joints_at_exposure([], t_exp) is None
    assert servo.joints_at_exposure(samples, 400 * _MS) == (samples[-1], 0.0)


def test_an_unsure_detection_does_not_replace_a_surer_one_for_long() -> None:
    servo = VisualServo(ServoConfig(anchor_joint_tolerance_px=5.0, anchor_hold_max_s=0.1), K)
    joints = JointAngles(0, 0.0, -0.5, 0.0)
    centre = (K.cx_px, K.cy_px)
    servo.on_detection(0, centre, joints)
    unsure = 10.0 / K.fx_px  # joints that may be 10 px off
    servo.on_detection(33 * _MS, (K.cx_px + 40.0, K.cy_px), joints, unsure)
    assert servo.detections_passed_over == 1
    held = servo.command(40 * _MS, JointAngles(40 * _MS, 0.0, -0.5, 0.0))
    assert held is not None
    assert abs(held.error_px[0]) < 1e-6  # still steered by the sure one
    servo.on_detection(66 * _MS, (K.cx_px + 40.0, K.cy_px), joints, 4.0 / K.fx_px)  # within the tolerance
    assert servo.detections_passed_over == 1
    servo.on_detection(99 * _MS, centre, joints, unsure)
    servo.on_detection(200 * _MS, (K.cx_px + 40.0, K.cy_px), joints, unsure)  # the sure one is 134 ms older
    taken = servo.command(201 * _MS, JointAngles(201 * _MS, 0.0, -0.5, 0.0))
    assert servo.detections_passed_over == 2
    assert taken is not None
    assert taken.error_px[0] == pytest.approx(40.0, abs=0.5)
    always = VisualServo(ServoConfig(anchor_hold_max_s=0.0), K)
    always.on_detection(0, centre, joints)
    always.on_detection(1, centre, joints, unsure)
    assert always.detections_passed_over == 0


def test_a_knock_between_joint_samples_does_not_overshoot_whichever_frame_it_falls_in() -> None:
    """servo-step's frames expose at 30 Hz against a 50 Hz joint stream (SIYI, MAVLink); a frame
    exposed during the 20-ms knock had its joints interpolated across it, up to 38 px off in the
    daemon, and the servo steered by that frame: 13-33 % overshoot on one seed in five. Angles in
    0.1 deg steps (SIYI's), 30 ms late, at exposure from the samples as the daemon takes them, over
    knock phases a third of a frame period apart.

    Moved on by the two newest samples' rate (before the commanded turn) the joints overshot while
    the servo braked: 19 % overshoot, no settling."""
    coarse = {"joint_delay_s": 0.03, "joint_rate_hz": 50.0, "joint_resolution_rad": math.radians(0.1)}
    for at in (1.0, 1.0099, 1.0297):
        _, metrics = kicked_hover(kick_at_s=at, exposure_joints_from_samples=True, **coarse)
        assert metrics.settle_s <= 0.3
        assert metrics.overshoot_fraction <= 0.08
    config = ServoConfig(anchor_hold_max_s=0.0)  # every detection taken, as before
    _, every = kicked_hover(kick_at_s=1.0099, exposure_joints_from_samples=True, config=config, **coarse)
    assert every.overshoot_fraction > 0.10

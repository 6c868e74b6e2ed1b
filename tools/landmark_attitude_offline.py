"""Offline: the attitude a fix would use, with and without the landmark attitude, in the simulator's world.

The world of tools/ahrs_closed_loop.py (the gimbal emulator stepped sample by sample with the
scenario's truth, jitter, vibration and field errors, the AHRS fed at each sample, the gimbal held
on landmark 0) plus, at 30 Hz, landmark 0's four corners projected from the *true* camera pose
(the boresight applied; with a rolling shutter each corner from the pose at its own row's time;
jittered by ``--corner-sigma-px``), stamped as the daemon would (the latency error subtracted)
and fused as the pipeline does, through the daemon's (wrong) intrinsics. No renderer and no
asyncio, so the figures do not depend on the machine's load; they leave out the detector's own
errors (tools/corner_error.py measures those). The error is the angle between the attitude read for the frame's
timestamp and the true camera attitude at its exposure, after a warm-up.

    python tools/landmark_attitude_offline.py --scenario field-realistic --seeds 1-5
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

import numpy as np

from pbvs_companion.clock import NS_PER_S
from pbvs_companion.config.estimation import AttitudeConfig, FilterConfig, LandmarkAttitudeConfig
from pbvs_companion.estimation.ahrs import AhrsEstimator
from pbvs_companion.estimation.landmark_azimuth import (
    make_landmark_attitude_filter,
    measure_landmark_attitude,
    moving_corner_sigma_px,
    rotation_vector,
)
from pbvs_companion.gimbal.protocol import Decoder, Encoder, WireImu
from pbvs_companion.messages import ImuSample
from pbvs_companion.model.declination import declination_rad
from pbvs_companion.sim.gimbal_sensors import camera_kinematics
from pbvs_companion.sim.render import landmark_points_ned
from pbvs_companion.sim.runner import _scene, _World, emulator_core
from pbvs_companion.sim.scenario import load_scenario, with_overrides

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from ahrs_closed_loop import _FcVelocityFeed, _parse_seeds, _pointing_joints

_FRAME_HZ = 30.0
# --no-readout-sensitivity: the rolling shutter's time coupling left out; --no-readout-velocity:
# the camera's travel over the readout left in (the correction turns the rows back, no more).
_OPTIONS = {"sensitivity": True, "velocity": True}


def _rolling_projection(pose_at, t_exp, readout_ns, corners_ned, K, dist, height_px):
    """The corners' pixels, each from the pose at its own row's time (middle row at ``t_exp``).

    ``pose_at(t_ns) -> (R_nc, camera NED)`` is the exact pose, as the renderer takes each band's:
    the truth log's 5-ms samples held at their rate are off by ``a dt^2 / 2`` (0.3 mrad at the
    jitter's 100 rad/s^2), which would read as a readout leftover the sensor does not have.
    """
    import cv2

    px = None
    rows = np.full(4, 0.5 * height_px)
    for _ in range(3 if readout_ns else 1):
        out = []
        for k in range(4):
            R, C = pose_at(t_exp + round(readout_ns * (rows[k] / height_px - 0.5)))
            pc = (corners_ned[k] - C) @ R
            if pc[2] <= 0.1:
                return None
            out.append(cv2.projectPoints(pc[None, :], np.zeros(3), np.zeros(3), K, dist)[0].reshape(2))
        px = np.array(out)
        rows = px[:, 1]
    return px


def _angles_deg(R_est: np.ndarray, R_true: np.ndarray) -> tuple[float, float]:
    """(turn about the vertical, tilt of the optical axis) of the estimate's error, degrees."""
    e = rotation_vector(R_est @ R_true.T)
    axis = R_true[:, 2]
    h = np.array([-axis[1], axis[0], 0.0])
    h /= max(float(np.linalg.norm(h)), 1e-9)
    return math.degrees(e[2]), math.degrees(float(e @ h))


def run(name: str, seed: int, *, enabled: bool, warmup_s: float, corner_sigma_px: float) -> dict[str, float]:
    scenario = with_overrides(load_scenario(name), seed=seed)
    world = _World(scenario)
    errors = world.field_errors
    start_ns = 1_000 * NS_PER_S
    core = emulator_core(scenario, world, start_ns)
    origin = world.origin
    est = AhrsEstimator(AttitudeConfig(), declination_rad(origin.lat_deg, origin.lon_deg, scenario.site.date, 0.0))
    la_config = LandmarkAttitudeConfig(enabled=True)
    f = make_landmark_attitude_filter(la_config) if enabled else None
    est.history.correction = f
    cam = scenario.camera
    K = np.array([[cam.fx_px, 0.0, cam.cx_px], [0.0, cam.fy_px, cam.cy_px], [0.0, 0.0, 1.0]])
    dist = np.asarray(cam.distortion, dtype=float)
    # The daemon's intrinsics: the scenario's calibration error (focal length and k1).
    K_daemon = K.copy()
    K_daemon[0, 0] *= 1.0 + errors.focal_error_fraction
    K_daemon[1, 1] *= 1.0 + errors.focal_error_fraction
    dist_daemon = np.zeros(5) if dist.size < 5 else dist.copy()
    dist_daemon[0] += errors.k1_error
    lm = _scene(scenario).landmarks[0]
    corners_ned = landmark_points_ned(lm)[1:]
    sc_lm = scenario.site.landmarks[0]
    width_m = sc_lm.size_m
    height_m = width_m if sc_lm.kind == "aruco" else sc_lm.chessboard_rows * sc_lm.square_m
    surveyed_yaw = math.radians(sc_lm.yaw_deg + float(errors.survey_yaw_deg[0]))
    yaw_sigma = math.radians(max(scenario.site.survey_yaw_sigma_deg, 0.01))
    velocity = _FcVelocityFeed(scenario, world, 10.0, start_ns)
    decoder, encoder = Decoder(), Encoder()
    rng = np.random.default_rng(seed + 77)
    frame_ns = round(NS_PER_S / _FRAME_HZ)
    next_cmd_ns = next_frame_ns = start_ns
    pending: list[tuple[int, np.ndarray, np.ndarray]] = []  # (stamp, R_true, pixels) until processed
    readout_ns = round(errors.rolling_shutter_ms * 1e6)

    def pose_at(t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """The true camera (boresight applied) at ``t_ns``, from the plant's log (the runner's ``_reported_pose``)."""
        t_s = (t_ns - start_ns) / NS_PER_S
        angles, rates = core.joints_rad(t_s, at_ns=t_ns)
        R_imu, _ = camera_kinematics(world.body_state(t_s), angles, rates)
        v = world.vehicle.state(t_s, geodetic=False)
        return R_imu @ errors.R_boresight, np.asarray(v.position_ned_m) + v.R_nb @ world.lever_arm_b

    la_config = la_config.model_copy(update={"rolling_shutter_ms": errors.rolling_shutter_ms})
    az_err, tilt_err, sig_az = [], [], []
    while True:
        t_ns = core.next_due_ns()
        t_s = (t_ns - start_ns) / NS_PER_S
        if t_s > scenario.duration_s:
            break
        if t_ns >= next_cmd_ns:
            core.receive(encoder.encode(_pointing_joints(world, t_s)), t_ns)
            next_cmd_ns += frame_ns
        velocity.step(t_ns, t_s, est)
        core.advance(t_ns)
        for event in decoder.feed(core.take_output()):
            if isinstance(event, WireImu):
                est.update(ImuSample(t_ns, event.accel_m_s2, event.gyro_rad_s, event.mag_ut, event.temperature_c))
        if t_ns >= next_frame_ns + readout_ns // 2:
            # The frame exposed at next_frame_ns, read out row by row around it.
            t_exp = next_frame_ns
            next_frame_ns += frame_ns
            px = _rolling_projection(pose_at, t_exp, readout_ns, corners_ned, K, dist, cam.height_px)
            if px is not None:
                px = px + rng.normal(0.0, corner_sigma_px, (4, 2))
                stamp = t_exp - round(errors.latency_error_ms * 1e6)
                pending.append((stamp, pose_at(t_exp)[0], px))
        # A frame is processed 80 ms after its exposure, as the daemon's pipeline would.
        while pending and pending[0][0] + 80_000_000 <= t_ns:
            stamp, R_true, px = pending.pop(0)
            _process(
                f,
                velocity,
                est,
                stamp,
                R_true,
                px,
                K_daemon,
                dist_daemon,
                width_m,
                height_m,
                surveyed_yaw,
                yaw_sigma,
                la_config,
                sc_lm,
            )
            att = est.history.attitude_at(stamp)
            R_read = est.history.rotation_at(stamp)
            if att is None or R_read is None or (stamp - start_ns) / NS_PER_S < warmup_s:
                continue
            az, tilt = _angles_deg(R_read, R_true)
            az_err.append(az)
            tilt_err.append(tilt)
            sig_az.append(math.degrees(att.sigma_azimuth_rad))
    a, t = np.asarray(az_err), np.asarray(tilt_err)
    out = {
        "azimuth_rms_deg": float(np.sqrt(np.mean(a**2))),
        "azimuth_mean_deg": float(np.mean(a)),
        "tilt_rms_deg": float(np.sqrt(np.mean(t**2))),
        "azimuth_sigma_deg": float(np.sqrt(np.mean(np.square(sig_az)))),
    }
    if f is not None and f.P is not None:
        out.update(
            used=f.counters.used,
            rejected=f.counters.rejected,
            time_offset_ms=1e3 * f.time_offset_s,
            boresight_deg=[round(math.degrees(x), 3) for x in f.b],
            boresight_sigma_deg=[round(math.degrees(math.sqrt(max(f.P[k, k], 0.0))), 3) for k in (3, 4, 5)],
            boresight_error_over_sigma=[
                round(float((f.b[k] - errors.boresight_rad[k]) / math.sqrt(max(f.P[k + 3, k + 3], 1e-30))), 2)
                for k in range(3)
            ],
        )
    out["truth_boresight_deg"] = [round(math.degrees(x), 3) for x in errors.boresight_rad]
    out["truth_latency_error_ms"] = errors.latency_error_ms
    return out


def _carried_velocity(
    sent: list[tuple[int, np.ndarray]], t_ns: int, max_gap_ns: int = 250_000_000
) -> np.ndarray | None:
    """The FC's velocity at ``t_ns`` as the pipeline reads it (``velocity_carried_at``): between two
    samples interpolated, past the newest carried on from the newest two."""
    for k in range(1, len(sent)):
        (t0, v0), (t1, v1) = sent[k - 1], sent[k]
        newest = k == len(sent) - 1
        if t0 <= t_ns <= t1 or (newest and t1 < t_ns <= t1 + max_gap_ns):
            return None if t1 - t0 > max_gap_ns else v0 + (t_ns - t0) / (t1 - t0) * (v1 - v0)
    return None


def _process(f, velocity, est, stamp, R_true, px, K, dist, width_m, height_m, yaw, yaw_sigma, cfg, sc_lm) -> None:
    """As the daemon's pipeline fuses a view (estimation/chain.py, ``_fuse_landmark_attitude``)."""
    del R_true
    if f is None:
        return
    t = stamp + f.time_shift_ns
    raw = est.history.raw_attitude_at(t)
    half_ns = 5_000_000
    before, after = est.history.raw_rotation_at(t - half_ns), est.history.raw_rotation_at(t + half_ns)
    if raw is None:
        return
    R_raw, sigmas = raw
    rate = accel_cam = rolling = None
    if before is not None and after is not None:
        rate = rotation_vector(after @ before.T) / (2 * half_ns * 1e-9)
        accel_cam = (
            R_raw.T @ (rotation_vector(after @ R_raw.T) - rotation_vector(R_raw @ before.T)) / (half_ns * 1e-9) ** 2
        )
        if cfg.rolling_shutter_ms > 0.0:
            rolling = (R_raw.T @ rate, cfg.rolling_shutter_ms * 1e-3, float(2 * K[1, 2] + 1))
    R_prior = f.corrected(R_raw)
    m = measure_landmark_attitude(
        px,
        stamp,
        width_m=width_m,
        height_m=height_m,
        yaw_rad=yaw,
        symmetry=1 if sc_lm.kind == "aruco" else 2,
        camera_matrix=K,
        distortion=dist,
        R_prior=R_prior,
        prior_azimuth_sigma_rad=f.sigmas(R_prior, sigmas)[1],
        corner_sigma_px=moving_corner_sigma_px(cfg, None if rate is None else R_raw.T @ rate, K[0, 0], 0.005),
        max_normal_deg=cfg.max_normal_deg,
        rolling_shutter=rolling,
        rate_change_cam_rad_s2=accel_cam if _OPTIONS["sensitivity"] else None,
        readout_velocity=_readout_velocity(velocity, t, R_raw, cfg),
    )
    if m is not None:
        level = math.radians(cfg.board_level_sigma_deg)
        f.update(m, R_raw, sigmas[0], sigmas[1], np.array([level, level, yaw_sigma]), rate)


def _readout_velocity(velocity, t_ns, R_raw, cfg):
    """As the pipeline's ``_readout_velocity`` (the FC velocity's 1-sigma its default 0.1 m/s)."""
    if cfg.rolling_shutter_ms <= 0.0 or not _OPTIONS["velocity"]:
        return None
    v = _carried_velocity(velocity.sent, t_ns)
    if v is None:
        return np.zeros(3), cfg.readout_speed_sigma_m_s
    return R_raw.T @ v, FilterConfig().velocity_sigma_m_s


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="field-realistic")
    p.add_argument("--seeds", default="1-5")
    p.add_argument("--warmup", type=float, default=10.0)
    p.add_argument("--corner-sigma-px", type=float, default=0.3)
    p.add_argument("--no-readout-sensitivity", action="store_true", help="leave the readout's time coupling out")
    p.add_argument("--no-readout-velocity", action="store_true", help="leave the camera's travel over the readout in")
    args = p.parse_args(argv)
    _OPTIONS["sensitivity"] = not args.no_readout_sensitivity
    _OPTIONS["velocity"] = not args.no_readout_velocity
    for seed in _parse_seeds(args.seeds):
        for enabled in (False, True):
            r = run(args.scenario, seed, enabled=enabled, warmup_s=args.warmup, corner_sigma_px=args.corner_sigma_px)
            print(args.scenario, seed, "landmark attitude" if enabled else "AHRS alone", r, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

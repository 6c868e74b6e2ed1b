"""Where the landmark is from where we think we are: gimbal pointing and the tracker's predictions.

Pure geometry for the daemon's servo and camera loops (docs/estimation.md, "Pointing").
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.estimation.attitude_history import AttitudeHistory
from pbvs_companion.messages import (
    AngleCommand,
    Detection,
    GnssReport,
    HeightEstimate,
    JointAngles,
    PositionEstimate,
    RateCommand,
    VehicleAttitude,
)
from pbvs_companion.model.camera import Intrinsics, normalize_pixel, project_point
from pbvs_companion.model.geodesy import local_ne_m
from pbvs_companion.model.rotation import body_to_ned, wrap_pi

_NS = 1_000_000_000
# A PBVS estimate older than this is no longer trusted to point the gimbal at the landmark.
POINTING_ESTIMATE_MAX_AGE_S = 2.0
POINTING_MAX_GNSS_HACC_M = 3.0

LatLonAlt = tuple[float, float, float]


def coasting_position(predicted: PositionEstimate | None, last: PositionEstimate | None) -> LatLonAlt | None:
    """The filter's prediction ``predicted`` (past its coast limit), for pointing only, while its
    1-sigma is a few metres; the altitude is the last estimate's.

    Past the coasting limit nothing is sent to the FC, but the last fixes carried on with their
    velocity still say where the landmark is to within the field of view; a sweep from scratch
    would take far longer to find it.
    """
    if predicted is None or last is None:
        return None
    cov = predicted.cov_ne_m2
    if math.sqrt(cov[0] + cov[3]) > POINTING_MAX_GNSS_HACC_M:
        return None
    return predicted.lat_deg, predicted.lon_deg, last.alt_m


def pointing_position(
    now_ns: int, coasting: LatLonAlt | None, estimate: PositionEstimate | None, gnss: GnssReport | None
) -> LatLonAlt | None:
    """Where we are, for pointing: the coasting filter, else a recent estimate, else good GNSS."""
    if coasting is not None:
        # The filter's prediction carries the aircraft's motion on: at 2 m/s the last fix alone
        # would be metres off after a second or two.
        return coasting
    if estimate is not None and now_ns - estimate.t_ns < POINTING_ESTIMATE_MAX_AGE_S * _NS:
        return estimate.lat_deg, estimate.lon_deg, estimate.alt_m
    if (
        gnss is not None
        and gnss.fix_type >= 3
        and math.isfinite(gnss.lat_deg)
        and math.isfinite(gnss.h_acc_m)
        and gnss.h_acc_m <= POINTING_MAX_GNSS_HACC_M
    ):
        # Degraded GNSS points the camera metres off: at 10 m that is out of view, and the sweep
        # finds the landmark sooner.
        return gnss.lat_deg, gnss.lon_deg, gnss.alt_m
    return None


def pointing_command(
    position: LatLonAlt, landmark: LatLonAlt, vehicle: VehicleAttitude, height: HeightEstimate | None
) -> AngleCommand:
    """Joint angles that put ``landmark`` on the optical axis from ``position`` (both lat/lon/alt)."""
    north, east = local_ne_m(landmark[0], landmark[1], position[0], position[1])
    alt_m = position[2]
    if height is not None:
        # The barometric height, not GNSS's altitude: a GNSS vertical error of 2-3 m, normal with
        # a good horizontal fix, tilts the camera 15 deg at 10 m, the landmark out of view.
        alt_m = height.height_above_landmark_m + landmark[2]
    to_landmark_n = np.array([-north, -east, alt_m - landmark[2]])
    R_nb = body_to_ned(vehicle.roll_rad, vehicle.pitch_rad, vehicle.yaw_rad)
    v_b = R_nb.T @ to_landmark_n
    yaw = math.atan2(v_b[1], v_b[0])
    pitch = -math.atan2(v_b[2], math.hypot(v_b[0], v_b[1]))
    return AngleCommand(yaw, pitch, 0.0)


def predicted_shift_px(
    history: AttitudeHistory, last: Detection, t_exposure_ns: int, intrinsics: Intrinsics
) -> tuple[float, float] | None:
    """Where the camera's own rotation since ``last`` moved the landmark in the image, in pixels.

    Gimbal stabilisation jitter moves the landmark by a hundred pixels between frames (3.3 deg of
    yaw is 120 px at 50 deg HFOV); the attitude history knows that motion, so the tracker's
    search region follows it instead of the landmark's past image velocity.
    """
    R_then = history.rotation_at(last.t_ns)
    R_now = history.rotation_at(t_exposure_ns)
    if R_then is None or R_now is None:
        return None
    x, y = normalize_pixel(last.center_px[0], last.center_px[1], intrinsics)
    ray_now = R_now.T @ (R_then @ np.array([x, y, 1.0]))
    if ray_now[2] <= 1e-3:
        return None
    u, v = project_point(ray_now, intrinsics)
    return u - last.center_px[0], v - last.center_px[1]


def expected_landmark_px(
    position: LatLonAlt,
    R_nc: NDArray[np.float64],
    landmark: LatLonAlt,
    intrinsics: Intrinsics,
    image_size_px: tuple[int, int],
) -> tuple[float, float] | None:
    """Where ``landmark`` should be in a frame taken from ``position`` with attitude ``R_nc``; None
    when it is behind the camera, at a grazing angle, or outside the image."""
    north, east = local_ne_m(landmark[0], landmark[1], position[0], position[1])
    to_landmark_ned = np.array([-north, -east, position[2] - landmark[2]])
    ray_cam = R_nc.T @ to_landmark_ned
    if ray_cam[2] <= 0.1 * np.linalg.norm(ray_cam):
        return None
    u, v = project_point(ray_cam, intrinsics)
    if not (0 <= u < image_size_px[0] and 0 <= v < image_size_px[1]):
        return None
    return u, v


def camera_displacement_ned_m(
    estimate: PositionEstimate | None, height: HeightEstimate | None, t_from_ns: int, t_to_ns: int
) -> tuple[NDArray[np.float64], float] | None:
    """How far the camera moved between two nearby instants, and its height at the first.

    From the filter's velocity: over the second or so a template lives, constant velocity is what
    the filter itself assumes. With it the template is warped by the landmark plane's homography,
    so range and perspective changes in flight are predicted too.
    """
    if estimate is None or height is None or abs(t_to_ns - estimate.t_ns) > _NS:
        return None
    displacement = np.asarray(estimate.vel_ned_m_s, dtype=np.float64) * ((t_to_ns - t_from_ns) / _NS)
    height_then_m = height.height_above_landmark_m + float(displacement[2])
    if height_then_m <= 0.5:
        return None
    return displacement, height_then_m


def joints_at(joints: Sequence[JointAngles], t_ns: int) -> JointAngles | None:
    """The joint angles at ``t_ns``, interpolated in time-ordered ``joints``; held past the ends."""
    if not joints:
        return None
    i = bisect.bisect_left(joints, t_ns, key=lambda j: j.t_ns)
    if i == 0:
        return joints[0]
    if i == len(joints):
        return joints[-1]
    a, b = joints[i - 1], joints[i]
    w = (t_ns - a.t_ns) / max(1, b.t_ns - a.t_ns)
    return JointAngles(
        t_ns,
        a.yaw_rad + w * (b.yaw_rad - a.yaw_rad),
        a.pitch_rad + w * (b.pitch_rad - a.pitch_rad),
        a.roll_rad + w * (b.roll_rad - a.roll_rad),
    )


# A gimbal that takes rates only (SIYI, MAVLink) is steered to an angle command at this gain: the
# error closes with a 0.25 s time constant, slower than the plants' 40 ms, so it does not ring.
ANGLE_TO_RATE_GAIN_PER_S = 4.0


def angle_to_rate(command: AngleCommand, joints: JointAngles, max_rate_rad_s: float) -> RateCommand:
    """The rate command that turns ``joints`` towards ``command`` (proportional, saturated; yaw the short way)."""

    def rate(error_rad: float) -> float:
        return max(-max_rate_rad_s, min(max_rate_rad_s, ANGLE_TO_RATE_GAIN_PER_S * error_rad))

    return RateCommand(rate(wrap_pi(command.yaw_rad - joints.yaw_rad)), rate(command.pitch_rad - joints.pitch_rad))


__all__ = [
    "ANGLE_TO_RATE_GAIN_PER_S",
    "POINTING_ESTIMATE_MAX_AGE_S",
    "POINTING_MAX_GNSS_HACC_M",
    "angle_to_rate",
    "camera_displacement_ned_m",
    "coasting_position",
    "expected_landmark_px",
    "joints_at",
    "pointing_command",
    "pointing_position",
    "predicted_shift_px",
]

"""LANDING_TARGET for ArduPilot's precision landing with a companion computer (``PLND_TYPE = 1``).

ArduPilot's documentation (ardupilot.org/dev/docs/mavlink-precision-landing.html): frame
``MAV_FRAME_BODY_FRD`` (12); with the target's body-frame position known, ``x``, ``y``, ``z`` and
``position_valid = 1``; with only its angles, ``angle_x``, ``angle_y`` and ``position_valid = 0``,
which ``AC_PrecLand_MAVLink`` turns into the direction ``(-tan(angle_y), tan(angle_x), 1)``
(forward, right, down). The gimbal camera's view and the height give the position, so both are
filled, consistently. The daemon sends it for the landing pad's accepted fixes, paced and never
stale (``[fc.landing_target]``, docs/flight-controller.md, "LANDING_TARGET").
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.messages import Fix, VehicleAttitude

MAV_FRAME_BODY_FRD = mavlink2.MAV_FRAME_BODY_FRD


@dataclass(frozen=True, slots=True)
class BodyTarget:
    """The landing target from the vehicle's origin in body FRD (metres), at ``t_ns``."""

    t_ns: int
    forward_m: float
    right_m: float
    down_m: float

    @property
    def distance_m(self) -> float:
        return math.sqrt(self.forward_m**2 + self.right_m**2 + self.down_m**2)


def target_in_body(
    t_ns: int,
    ray_cam: NDArray[np.float64],
    R_nc: NDArray[np.float64],
    R_nb: NDArray[np.float64],
    height_above_target_m: float,
    lever_arm_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> BodyTarget | None:
    """The target seen along the camera ray ``ray_cam`` (camera frame, any length), its plane
    ``height_above_target_m`` below the camera, in the body frame; None for a ray not below the horizon."""
    ray_ned = np.asarray(R_nc, dtype=float) @ np.asarray(ray_cam, dtype=float)
    if ray_ned[2] <= 1e-6 or height_above_target_m <= 0.0:
        return None
    from_camera_ned = ray_ned * (height_above_target_m / ray_ned[2])
    from_body_ned = from_camera_ned + np.asarray(R_nb, dtype=float) @ np.asarray(lever_arm_body_m, dtype=float)
    f, r, d = (float(v) for v in np.asarray(R_nb, dtype=float).T @ from_body_ned)
    return BodyTarget(t_ns, f, r, d)


def target_from_fix(
    fix: Fix,
    landmark_alt_m: float,
    R_nb: NDArray[np.float64],
    *,
    t_ns: int | None = None,
    moved_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> BodyTarget:
    """The landmark of ``fix`` from the body origin in body FRD: the fix is the camera ray met with
    the landmark's plane at the height, lever arm removed (estimation/fix.py), so this is that ray.
    ``t_ns`` (default the exposure): the time it is given for, the vehicle ``moved_ned_m`` since the
    exposure, ``R_nb`` the body's attitude then."""
    to_landmark_ned = np.array([-fix.north_m, -fix.east_m, fix.alt_m - landmark_alt_m]) - np.asarray(moved_ned_m)
    f, r, d = (float(v) for v in np.asarray(R_nb, dtype=float).T @ to_landmark_ned)
    return BodyTarget(fix.t_ns if t_ns is None else t_ns, f, r, d)


def attitude_at(history: Sequence[VehicleAttitude], t_ns: int, hold_ns: int = 0) -> VehicleAttitude | None:
    """The FC's attitude at ``t_ns``, interpolated in time-ordered ``history`` (yaw the short way
    round); the newest held up to ``hold_ns`` past it (one stream period); None outside that.
    AC_PrecLand turns the vector with its attitude ``PLND_LAG`` before the arrival: the body frame
    must be that one, not whichever is newest."""
    i = bisect.bisect_left(history, t_ns, key=lambda a: a.t_ns)
    if i == len(history) and history and t_ns - history[-1].t_ns <= hold_ns:
        return history[-1]
    if i == len(history) or (i == 0 and history[0].t_ns != t_ns):
        return None
    b = history[i]
    if b.t_ns == t_ns:
        return b
    a = history[i - 1]
    w = (t_ns - a.t_ns) / (b.t_ns - a.t_ns)
    yaw = a.yaw_rad + w * math.remainder(b.yaw_rad - a.yaw_rad, 2.0 * math.pi)
    return VehicleAttitude(
        t_ns, a.roll_rad + w * (b.roll_rad - a.roll_rad), a.pitch_rad + w * (b.pitch_rad - a.pitch_rad), yaw
    )


class LandingTargetSender:
    """Paces LANDING_TARGET: at most ``rate_hz``, and never a target older than ``max_age_s`` at
    the send (AC_PrecLand would steer to where the pad was); the counters say what was held."""

    def __init__(self, rate_hz: float, max_age_s: float) -> None:
        # A tenth of the period's slack: frames at 30 Hz then give 10 Hz, not every fourth frame.
        self._period_ns = round(0.9e9 / rate_hz)
        self._max_age_ns = round(max_age_s * 1e9)
        self._last_sent_ns: int | None = None
        self.sent = 0
        self.stale = 0
        self.paced = 0
        self.no_attitude = 0  # the sender's caller had no FC attitude around the exposure

    def message(
        self, target: BodyTarget, now_ns: int, exposure_ns: int | None = None
    ) -> mavlink2.MAVLink_landing_target_message | None:
        """The message to send now for ``target`` (seen at ``exposure_ns``, default its own time),
        or None (its sight too old, too soon after the last, not below)."""
        if now_ns - (target.t_ns if exposure_ns is None else exposure_ns) > self._max_age_ns:
            self.stale += 1
            return None
        if self._last_sent_ns is not None and now_ns - self._last_sent_ns < self._period_ns:
            self.paced += 1
            return None
        # Stamped at the time the vector is given for, on the clock VISION_POSITION_ESTIMATE's
        # usec uses (ArduCopter keeps it; it aligns by PLND_LAG).
        msg = landing_target(target, target.t_ns // 1000)
        if msg is not None:
            self._last_sent_ns = now_ns
            self.sent += 1
        return msg

    def counters(self) -> dict[str, int]:
        return {"sent": self.sent, "stale": self.stale, "paced": self.paced, "no_attitude": self.no_attitude}


def landing_target(target: BodyTarget, time_usec: int) -> mavlink2.MAVLink_landing_target_message | None:
    """The message for ``target`` (None if it is not below the vehicle: the angles form needs z > 0)."""
    if target.down_m <= 0.0 or not math.isfinite(target.distance_m):
        return None
    return mavlink2.MAVLink_landing_target_message(
        time_usec=time_usec,
        target_num=0,
        frame=MAV_FRAME_BODY_FRD,
        angle_x=math.atan2(target.right_m, target.down_m),
        angle_y=math.atan2(-target.forward_m, target.down_m),
        distance=target.distance_m,
        size_x=0.0,
        size_y=0.0,
        x=target.forward_m,
        y=target.right_m,
        z=target.down_m,
        q=(1.0, 0.0, 0.0, 0.0),
        type=mavlink2.LANDING_TARGET_TYPE_VISION_FIDUCIAL,
        position_valid=1,
    )


__all__ = [
    "MAV_FRAME_BODY_FRD",
    "BodyTarget",
    "LandingTargetSender",
    "attitude_at",
    "landing_target",
    "target_from_fix",
    "target_in_body",
]

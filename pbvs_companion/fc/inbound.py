"""Validation of every MAVLink message the daemon consumes, at the boundary (pure); see docs/flight-controller.md.

Each consumed message from the locked autopilot is checked before it becomes a typed message:
its fields against :data:`RANGES` (pbvs_companion/inbound.py gives the reasons, as at the gimbal
boundary), and each timestamped stream in time order. A refused message is never used, not even
as proof of life.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pbvs_companion.fc.gpstime import PLAUSIBLE_UNIX_US
from pbvs_companion.inbound import OUT_OF_RANGE, range_reason

# Slack on angle ranges: float32 rounding of +-pi, and an FC's own wrap.
_ANGLE_SLACK_RAD = 1e-3
PI = math.pi + _ANGLE_SLACK_RAD
HALF_PI = math.pi / 2 + _ANGLE_SLACK_RAD
# No airframe this daemon serves turns faster than this (ArduPilot's ACRO limits are ~12 rad/s).
MAX_BODY_RATE_RAD_S = 50.0
# Speeds and heights a UAV can have: 100 m/s in any axis; -1 km (Dead Sea shores, a baro in a
# mine) to 20 km MSL. An "altitude 2 000 km" is no aircraft.
MAX_SPEED_CM_S = 10_000
MIN_ALT_MM = -1_000_000
MAX_ALT_MM = 20_000_000
MIN_UNIX_US, MAX_UNIX_US = PLAUSIBLE_UNIX_US  # SYSTEM_TIME's UTC; 0 means unknown
GPS_FIX_TYPE_MAX = 8  # GPS_FIX_TYPE_PPP
_GPS_FIX_TYPE_2D = 2
# A stream whose stamps step back (a replayed or reordered frame, or the FC rebooted) is refused
# until this many consecutive frames advance from the new stamp: then it is a new epoch.
RESYNC_FRAMES = 3
_UINT32 = 1 << 32
# A float32 unit quaternion is unit to 1e-6; more than this off is a corrupt or unnormalised one.
QUATERNION_NORM_TOLERANCE = 1e-2
# SCALED_PRESSURE's press_abs (hPa): 30-120 kPa, from 9 km up to a pressure no weather reaches.
MIN_PRESSURE_HPA, MAX_PRESSURE_HPA = 300.0, 1200.0
_RATES = (
    ("rollspeed", -MAX_BODY_RATE_RAD_S, MAX_BODY_RATE_RAD_S),
    ("pitchspeed", -MAX_BODY_RATE_RAD_S, MAX_BODY_RATE_RAD_S),
    ("yawspeed", -MAX_BODY_RATE_RAD_S, MAX_BODY_RATE_RAD_S),
)

Range = tuple[str, float, float]

_LAT_LON = (("lat", -900_000_000, 900_000_000), ("lon", -1_800_000_000, 1_800_000_000))
_ORIGIN = (
    ("latitude", -900_000_000, 900_000_000),
    ("longitude", -1_800_000_000, 1_800_000_000),
    ("altitude", MIN_ALT_MM, MAX_ALT_MM),
)
RANGES: dict[str, tuple[Range, ...]] = {
    "ATTITUDE": (
        ("roll", -PI, PI),
        ("pitch", -HALF_PI, HALF_PI),
        ("yaw", -2 * math.pi, 2 * math.pi),
        *_RATES,
    ),
    "ATTITUDE_QUATERNION": (
        ("q1", -1.0 - QUATERNION_NORM_TOLERANCE, 1.0 + QUATERNION_NORM_TOLERANCE),
        ("q2", -1.0 - QUATERNION_NORM_TOLERANCE, 1.0 + QUATERNION_NORM_TOLERANCE),
        ("q3", -1.0 - QUATERNION_NORM_TOLERANCE, 1.0 + QUATERNION_NORM_TOLERANCE),
        ("q4", -1.0 - QUATERNION_NORM_TOLERANCE, 1.0 + QUATERNION_NORM_TOLERANCE),
        *_RATES,
    ),
    "SCALED_PRESSURE": (("press_abs", MIN_PRESSURE_HPA, MAX_PRESSURE_HPA), ("temperature", -8000, 8500)),
    # ArduPilot's compass_variance is a normalised innovation (1 = at the EKF's gate).
    "EKF_STATUS_REPORT": (("compass_variance", 0.0, 1000.0),),
    "GPS_RAW_INT": (
        ("fix_type", 0, GPS_FIX_TYPE_MAX),
        *_LAT_LON,
        ("alt", MIN_ALT_MM, MAX_ALT_MM),
    ),
    "GLOBAL_POSITION_INT": (
        *_LAT_LON,
        ("alt", MIN_ALT_MM, MAX_ALT_MM),
        ("vx", -MAX_SPEED_CM_S, MAX_SPEED_CM_S),
        ("vy", -MAX_SPEED_CM_S, MAX_SPEED_CM_S),
        ("vz", -MAX_SPEED_CM_S, MAX_SPEED_CM_S),
    ),
    "HOME_POSITION": _ORIGIN,
    "GPS_GLOBAL_ORIGIN": _ORIGIN,
}
# The stamp that orders each timestamped stream, and whether it is a wrapping uint32.
STAMPS: dict[str, tuple[str, bool]] = {
    "ATTITUDE": ("time_boot_ms", True),
    "ATTITUDE_QUATERNION": ("time_boot_ms", True),
    "SCALED_PRESSURE": ("time_boot_ms", True),
    "GLOBAL_POSITION_INT": ("time_boot_ms", True),
    "SYSTEM_TIME": ("time_boot_ms", True),
    "GPS_RAW_INT": ("time_usec", False),
}


def _system_time(msg: Any) -> str | None:
    t = msg.time_unix_usec
    if t != 0 and not MIN_UNIX_US <= t <= MAX_UNIX_US:
        return f"SYSTEM_TIME.time_unix_usec: {OUT_OF_RANGE}"
    return None


def _gps_raw_int(msg: Any) -> str | None:
    # A fix at exactly 0/0 is a receiver that reports a fix it does not have.
    if msg.fix_type >= _GPS_FIX_TYPE_2D and msg.lat == 0 and msg.lon == 0:
        return "GPS_RAW_INT.lat: fix at 0/0"
    return None


def _attitude_quaternion(msg: Any) -> str | None:
    norm = math.sqrt(msg.q1 * msg.q1 + msg.q2 * msg.q2 + msg.q3 * msg.q3 + msg.q4 * msg.q4)
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        return "ATTITUDE_QUATERNION.q: not a unit quaternion"
    return None


_EXTRA: dict[str, Callable[[Any], str | None]] = {
    "SYSTEM_TIME": _system_time,
    "GPS_RAW_INT": _gps_raw_int,
    "ATTITUDE_QUATERNION": _attitude_quaternion,
}


def field_reason(msg: Any) -> str | None:
    """Why a decoded message's fields cannot be (non-finite, out of range), or None if they can."""
    mtype = msg.get_type()
    for name, lo, hi in RANGES.get(mtype, ()):
        reason = range_reason(f"{mtype}.{name}", getattr(msg, name), lo, hi)
        if reason is not None:
            return reason
    extra = _EXTRA.get(mtype)
    return extra(msg) if extra is not None else None


@dataclass(slots=True)
class _Order:
    last: int
    candidate: int | None = None
    candidate_frames: int = 0


def _ahead(new: int, old: int, wraps: bool) -> int:
    """``new - old``; for a wrapping uint32 the shorter way round."""
    if not wraps:
        return new - old
    return (new - old + _UINT32 // 2) % _UINT32 - _UINT32 // 2


class InboundValidator:
    """Fields and per-stream time order of the messages from the locked autopilot."""

    def __init__(self) -> None:
        self._order: dict[str, _Order] = {}

    def reset(self) -> None:
        """Forget the streams' time order (a new autopilot, or the link came back after a loss)."""
        self._order.clear()

    def check(self, msg: Any) -> str | None:
        """The reason ``msg`` is refused, or None if it may be used."""
        reason = field_reason(msg)
        if reason is not None:
            return reason
        mtype = msg.get_type()
        stamp = STAMPS.get(mtype)
        if stamp is None:
            return None
        name, wraps = stamp
        return self._in_order(mtype, name, int(getattr(msg, name)), wraps)

    def _in_order(self, mtype: str, name: str, t: int, wraps: bool) -> str | None:
        order = self._order.get(mtype)
        if order is None:
            self._order[mtype] = _Order(t)
            return None
        if _ahead(t, order.last, wraps) >= 0:
            order.last, order.candidate, order.candidate_frames = t, None, 0
            return None
        # Behind: a new epoch only once RESYNC_FRAMES frames in a row advance from it.
        if order.candidate is not None and _ahead(t, order.candidate, wraps) > 0:
            order.candidate, order.candidate_frames = t, order.candidate_frames + 1
        else:
            order.candidate, order.candidate_frames = t, 1
        if order.candidate_frames >= RESYNC_FRAMES:
            order.last, order.candidate, order.candidate_frames = t, None, 0
            return None
        return f"{mtype}.{name}: out of order"

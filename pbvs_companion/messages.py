"""The data messages passed between stages: frozen, slotted dataclasses, units in the field names.

Every ``t_ns`` is when the sample was taken (a frame: its exposure mid-time) on the host monotonic
clock, never its arrival. Frames and signs (NED, body, OpenCV camera): docs/conventions.md. The
daemon's events are in :mod:`pbvs_companion.events`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One gimbal IMU sample in the camera frame.

    ``accel_m_s2`` is specific force (what an accelerometer measures: +9.81 along the axis that
    points *up* at rest), ``gyro_rad_s`` is the angular rate of the camera frame, ``mag_ut`` the
    raw (uncalibrated) magnetic field.
    """

    t_ns: int
    accel_m_s2: Vec3
    gyro_rad_s: Vec3
    mag_ut: Vec3
    temperature_c: float


@dataclass(frozen=True, slots=True)
class BaroSample:
    """One barometer sample: the gimbal's (rigid with the camera) or the FC's (SCALED_PRESSURE)."""

    t_ns: int
    pressure_pa: float
    temperature_c: float


@dataclass(frozen=True, slots=True)
class JointAngles:
    """Gimbal encoder angles. Signs: yaw right-positive, pitch up-positive, roll right-down-positive."""

    t_ns: int
    yaw_rad: float
    pitch_rad: float
    roll_rad: float


@dataclass(frozen=True, slots=True)
class GimbalAttitude:
    """The attitude a gimbal reports of its camera (SIYI, MAVLink Gimbal Protocol v2), in radians.

    Roll and pitch are measured from the horizon (``tilt_frame = "horizon"``, what stabilised
    gimbals report) or from the vehicle's body (``"vehicle"``, joint angles); yaw from the
    vehicle's nose (``yaw_frame = "vehicle"``) or from true north (``"earth"``). Signs as in
    :class:`JointAngles`. Rates are None where the gimbal does not report them.
    """

    t_ns: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    tilt_frame: str = "horizon"
    yaw_frame: str = "vehicle"
    yaw_rate_rad_s: float | None = None
    pitch_rate_rad_s: float | None = None


@dataclass(frozen=True, slots=True)
class GimbalStatus:
    """The gimbal controller's own view of itself."""

    t_ns: int
    mode: int
    error_flags: int
    command_age_ms: float


@dataclass(frozen=True, slots=True)
class RateCommand:
    """Axis rate command to the gimbal (same sign conventions as JointAngles)."""

    yaw_rate_rad_s: float
    pitch_rate_rad_s: float
    roll_rate_rad_s: float = 0.0


@dataclass(frozen=True, slots=True)
class AngleCommand:
    """Absolute joint-angle command, for search patterns and initial pointing."""

    yaw_rad: float
    pitch_rad: float
    roll_rad: float = 0.0


# The detector name of a detection the template matcher made (vision/template.py).
TEMPLATE_SUFFIX = "+template"


@dataclass(frozen=True, slots=True)
class Detection:
    """One landmark seen in one frame.

    ``center_px`` is the sub-pixel landmark centre in the *distorted* (raw) image; consumers
    undistort it through the camera model. ``t_ns`` is the frame's exposure mid-time.
    """

    t_ns: int
    center_px: tuple[float, float]
    corners_px: tuple[tuple[float, float], ...]
    marker_id: int | None
    quality: float
    detector: str
    # Relative 1-sigma of the landmark's apparent size where the four corners' fit cannot tell it
    # (a board refined through a smear: see ChessboardDetector.refine_from); None: the fit can.
    size_sigma_rel: float | None = None

    @property
    def matched(self) -> bool:
        """Found by template matching through a smeared frame, not by the detector itself."""
        return self.detector.endswith(TEMPLATE_SUFFIX)


@dataclass(frozen=True, slots=True)
class CameraAttitude:
    """Camera attitude in the paper's angles (see pbvs_companion.model.rotation).

    ``tilt_rad`` is theta, the optical axis's angle from nadir (0 = straight down);
    ``azimuth_rad`` is psi, the direction the camera looks, clockwise from *true* north;
    ``roll_rad`` is phi, the image rotation about the optical axis.
    """

    t_ns: int
    roll_rad: float
    tilt_rad: float
    azimuth_rad: float
    sigma_tilt_rad: float = 0.0
    sigma_azimuth_rad: float = 0.0
    sigma_roll_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class HeightEstimate:
    """Height of the camera above the landmark plane."""

    t_ns: int
    height_above_landmark_m: float
    sigma_m: float
    # The error's split when the height leans on landmark ranges, whose rays come from the camera
    # attitude: ``tilt_coupling_m_per_rad`` is d(height error)/d(camera tilt error), and
    # ``sigma_independent_m`` the 1-sigma of the rest. None: no split is known (``sigma_m`` is all).
    sigma_independent_m: float | None = None
    tilt_coupling_m_per_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class Fix:
    """One per-frame position fix of the UAV body origin.

    ``north_m``/``east_m`` are the UAV's offset from the landmark; ``cov_ne_m2`` is the 2x2
    north/east covariance, row-major. ``sigma_alt_m`` is the 1-sigma of ``alt_m`` (NaN = unknown).
    ``slow_ne_m`` (row-major 2 x k, or None) is the part of that error which wanders over seconds:
    the north/east displacement per 1-sigma of the azimuth (column 0), of the height (column 1)
    and of the tilt's slow part (column 2, when k is 3).
    """

    t_ns: int
    landmark_id: int | None
    lat_deg: float
    lon_deg: float
    alt_m: float
    north_m: float
    east_m: float
    cov_ne_m2: tuple[float, float, float, float]
    sigma_alt_m: float = math.nan
    slow_ne_m: tuple[float, ...] | None = None


@dataclass(frozen=True, slots=True)
class PositionEstimate:
    """The position filter's output for the flight controller.

    ``t_ns`` is the time the estimate is valid at (the exposure time of the newest fix it has
    absorbed, or later when propagated). ``reset_counter`` increments on every jump the filter
    makes (re-initialisation, landmark change), as VISION_POSITION_ESTIMATE expects.
    """

    t_ns: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned_m_s: Vec3
    cov_ne_m2: tuple[float, float, float, float]
    sigma_down_m: float
    sigma_vel_m_s: float
    reset_counter: int
    healthy: bool


@dataclass(frozen=True, slots=True)
class GnssReport:
    """The flight controller's GNSS state (from GPS_RAW_INT). NaN means unknown."""

    t_ns: int
    fix_type: int
    hdop: float
    h_acc_m: float
    satellites: int
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, slots=True)
class VehicleAttitude:
    """The flight controller's body attitude (from ATTITUDE), aerospace ZYX Euler angles."""

    t_ns: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class VehicleQuaternion:
    """The FC's body attitude (ATTITUDE_QUATERNION), ``q_nb = (w, x, y, z)`` body to NED, yaw true.

    ``t_ns`` is the FC's ``time_boot_ms`` mapped onto the host clock; ``compass_variance`` is the
    newest EKF_STATUS_REPORT's (a normalised innovation, 1 at the EKF's gate; 0 if none came).
    """

    t_ns: int
    q_nb: tuple[float, float, float, float]
    rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    compass_variance: float = 0.0


@dataclass(frozen=True, slots=True)
class VehicleVelocity:
    """The flight controller's EKF velocity (from GLOBAL_POSITION_INT), NED."""

    t_ns: int
    vel_ned_m_s: tuple[float, float, float]

"""Pure encoders from a PositionEstimate to the MAVLink messages the autopilots consume.

Units at this edge: lat/lon int32 degE7, altitude metres MSL (float) or mm (int), velocities m/s,
accuracies one-sigma metres. GPS_INPUT's ``hdop`` is unitless (ArduPilot stores it x100).

Accuracy mapping (docs/flight-controller.md, "Accuracy mapping"):

* ``horiz_accuracy = sqrt(largest eigenvalue of the N/E covariance)``: the one-sigma error along
  the worst axis, never the optimistic mean.
* ``hdop = horiz_accuracy / uere_m`` (default 1 m), so EKF3's alignment gate (hdop <= 2.5)
  passes only while the fix is better than 2.5 m one-sigma, and GPS_HDOP_GOOD=140 (arming)
  only while it is better than 1.4 m.
* ``satellites_visible`` is a configured constant (>= 6, EKF3's alignment minimum) with a 3D fix
  and 0 otherwise: a camera has no satellites, the accuracy fields carry the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.messages import GnssReport, PositionEstimate, VehicleAttitude

# WGS84
WGS84_A_M = 6_378_137.0
WGS84_E2 = 6.694_379_990_141_316e-3

GPS_FIX_TYPE_NO_FIX = mavlink2.GPS_FIX_TYPE_NO_FIX
GPS_FIX_TYPE_3D = mavlink2.GPS_FIX_TYPE_3D_FIX

IGNORE_ALT = mavlink2.GPS_INPUT_IGNORE_FLAG_ALT
IGNORE_VDOP = mavlink2.GPS_INPUT_IGNORE_FLAG_VDOP
IGNORE_VEL_HORIZ = mavlink2.GPS_INPUT_IGNORE_FLAG_VEL_HORIZ
IGNORE_VEL_VERT = mavlink2.GPS_INPUT_IGNORE_FLAG_VEL_VERT
IGNORE_SPEED_ACC = mavlink2.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY
IGNORE_HORIZ_ACC = mavlink2.GPS_INPUT_IGNORE_FLAG_HORIZONTAL_ACCURACY
IGNORE_VERT_ACC = mavlink2.GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY

UNKNOWN_ACCURACY_M = 999.0  # sent instead of NaN: NaN accuracy once crashed ArduPilot SITL
HDOP_MAX = 99.99
HDOP_MIN = 0.01
# VPE carries an attitude we do not measure; echo the FC's with an uninformative variance.
ANGLE_VARIANCE_UNKNOWN_RAD2 = math.pi**2
UINT32_MAX = 0xFFFFFFFF


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """The EKF origin (or home): WGS84 lat/lon degrees, altitude metres MSL."""

    lat_deg: float
    lon_deg: float
    alt_m: float


def deg_e7(angle_deg: float) -> int:
    """Degrees to MAVLink int32 degE7, rounded to nearest."""
    return round(angle_deg * 1e7)


def _radii_m(lat_rad: float) -> tuple[float, float]:
    """Meridional and prime-vertical radii of curvature at a latitude."""
    s2 = math.sin(lat_rad) ** 2
    w = math.sqrt(1.0 - WGS84_E2 * s2)
    return WGS84_A_M * (1.0 - WGS84_E2) / w**3, WGS84_A_M / w


def ned_from_origin(lat_deg: float, lon_deg: float, alt_m: float, origin: GeoOrigin) -> tuple[float, float, float]:
    """Local tangent-plane NED (m) of a point relative to ``origin`` (good to cm within a few km)."""
    lat0 = math.radians(origin.lat_deg)
    m_r, n_r = _radii_m(lat0)
    d_lon = (lon_deg - origin.lon_deg + 540.0) % 360.0 - 180.0
    # Sea-level radii, as ArduPilot's Location and PX4's map projection use: the EKF's own frame.
    north = math.radians(lat_deg - origin.lat_deg) * m_r
    east = math.radians(d_lon) * n_r * math.cos(lat0)
    return north, east, -(alt_m - origin.alt_m)


def offset_position(lat_deg: float, lon_deg: float, d_north_m: float, d_east_m: float) -> tuple[float, float]:
    """Move a WGS84 position by a small N/E offset in metres (inverse of :func:`ned_from_origin`)."""
    m_r, n_r = _radii_m(math.radians(lat_deg))
    d_lat = math.degrees(d_north_m / m_r)
    d_lon = math.degrees(d_east_m / (n_r * math.cos(math.radians(lat_deg))))
    return lat_deg + d_lat, lon_deg + d_lon


def shift_estimate(
    est: PositionEstimate, d_north_m: float, d_east_m: float, v_north_m_s: float = 0.0, v_east_m_s: float = 0.0
) -> PositionEstimate:
    """The estimate moved by an N/E offset, with the offset's rate added to its velocity."""
    if d_north_m == 0.0 and d_east_m == 0.0 and v_north_m_s == 0.0 and v_east_m_s == 0.0:
        return est
    lat, lon = offset_position(est.lat_deg, est.lon_deg, d_north_m, d_east_m)
    vn, ve, vd = est.vel_ned_m_s
    return replace(est, lat_deg=lat, lon_deg=lon, vel_ned_m_s=(vn + v_north_m_s, ve + v_east_m_s, vd))


def horizontal_accuracy_m(est: PositionEstimate) -> float:
    """One-sigma horizontal error along the worst axis: sqrt of the N/E covariance's largest eigenvalue."""
    a, b, c, d = est.cov_ne_m2
    off = 0.5 * (b + c)
    half_tr = 0.5 * (a + d)
    disc = math.sqrt(max(0.0, (0.5 * (a - d)) ** 2 + off * off))
    lam = half_tr + disc
    if not math.isfinite(lam) or lam < 0.0:
        return math.nan
    return math.sqrt(lam)


def is_fresh(est: PositionEstimate, now_ns: int, max_age_ms: float) -> bool:
    """True if the estimate is no older than ``max_age_ms`` (and not from the future by more)."""
    age_ns = now_ns - est.t_ns
    return -max_age_ms * 1e6 <= age_ns <= max_age_ms * 1e6


def _finite_or(value: float, fallback: float) -> float:
    return value if math.isfinite(value) else fallback


def _accuracies_m(est: PositionEstimate) -> tuple[float, float]:
    """Horizontal and vertical one-sigma as sent: never NaN (UNKNOWN_ACCURACY_M instead)."""
    return _finite_or(horizontal_accuracy_m(est), UNKNOWN_ACCURACY_M), _finite_or(est.sigma_down_m, UNKNOWN_ACCURACY_M)


def fix_is_usable(est: PositionEstimate) -> bool:
    """Healthy, with a finite position and horizontal accuracy."""
    return (
        est.healthy
        and math.isfinite(est.lat_deg)
        and math.isfinite(est.lon_deg)
        and math.isfinite(est.alt_m)
        and math.isfinite(horizontal_accuracy_m(est))
    )


def gps_input(
    est: PositionEstimate,
    *,
    gps_id: int,
    time_week: int,
    time_week_ms: int,
    time_usec: int,
    uere_m: float = 1.0,
    satellites_healthy: int = 10,
    receiver: GnssReport | None = None,
) -> mavlink2.MAVLink_gps_input_message:
    """GPS_INPUT (232) for ArduPilot's MAVLink GPS driver (GPSn_TYPE=14).

    fix_type is 3 only for a usable fix, else NO_FIX (1). time_week/time_week_ms are the fix's
    validity time in GPS time (0/0 when the FC's UTC is unknown); yaw is 0 (= no GPS yaw).
    ``receiver`` (the GNSS passthrough only): the receiver's own fix type, HDOP and satellite
    count are sent instead of the PBVS mapping.
    """
    usable = fix_is_usable(est)
    h_acc, v_acc = _accuracies_m(est)
    flags = 0
    vn, ve, vd = est.vel_ned_m_s
    if not (math.isfinite(vn) and math.isfinite(ve)):
        flags |= IGNORE_VEL_HORIZ | IGNORE_SPEED_ACC
        vn = ve = 0.0
    if not math.isfinite(vd):
        flags |= IGNORE_VEL_VERT
        vd = 0.0
    speed_acc = est.sigma_vel_m_s
    if not math.isfinite(speed_acc):
        flags |= IGNORE_SPEED_ACC
        speed_acc = 0.0
    if not math.isfinite(est.sigma_down_m):
        flags |= IGNORE_VERT_ACC | IGNORE_VDOP
    alt = est.alt_m
    if not math.isfinite(alt):
        flags |= IGNORE_ALT
        alt = 0.0
    lat = deg_e7(est.lat_deg) if math.isfinite(est.lat_deg) else 0
    lon = deg_e7(est.lon_deg) if math.isfinite(est.lon_deg) else 0
    fix_type = GPS_FIX_TYPE_3D if usable else GPS_FIX_TYPE_NO_FIX
    hdop = h_acc / uere_m
    satellites = satellites_healthy if usable else 0
    if receiver is not None and usable:
        fix_type = receiver.fix_type
        hdop = receiver.hdop if math.isfinite(receiver.hdop) else hdop
        satellites = max(0, receiver.satellites)
    return mavlink2.MAVLink_gps_input_message(
        time_usec=max(0, time_usec),
        gps_id=gps_id,
        ignore_flags=flags,
        time_week_ms=time_week_ms,
        time_week=time_week,
        fix_type=fix_type,
        lat=lat,
        lon=lon,
        alt=alt,
        hdop=min(HDOP_MAX, max(HDOP_MIN, hdop)),
        vdop=min(HDOP_MAX, max(HDOP_MIN, v_acc / uere_m)),
        vn=vn,
        ve=ve,
        vd=vd,
        speed_accuracy=speed_acc,
        horiz_accuracy=h_acc,
        vert_accuracy=v_acc,
        satellites_visible=satellites,
        yaw=0,
    )


def gnss_estimate(
    report: GnssReport,
    *,
    vel_ne_m_s: tuple[float, float] = (math.nan, math.nan),
    v_acc_m: float = math.nan,
    uere_m: float = 1.0,
) -> PositionEstimate:
    """The FC's own GNSS fix as an estimate, for the GNSS passthrough (never a PBVS fix).

    The 1-sigma is the receiver's h_acc, else HDOP x ``uere_m``; healthy only with a 3D fix and
    a known accuracy. Unknown velocity and vertical accuracy stay NaN (the encoders flag them).
    """
    sigma_m = report.h_acc_m if math.isfinite(report.h_acc_m) else report.hdop * uere_m
    var = sigma_m * sigma_m
    return PositionEstimate(
        t_ns=report.t_ns,
        lat_deg=report.lat_deg,
        lon_deg=report.lon_deg,
        alt_m=report.alt_m,
        vel_ned_m_s=(vel_ne_m_s[0], vel_ne_m_s[1], math.nan),
        cov_ne_m2=(var, 0.0, 0.0, var),
        sigma_down_m=v_acc_m,
        sigma_vel_m_s=math.nan,
        reset_counter=0,
        healthy=report.fix_type >= GPS_FIX_TYPE_3D and math.isfinite(sigma_m),
    )


def vpe_covariance(est: PositionEstimate) -> list[float]:
    """Upper triangle (row-major, 21 floats) of the 6x6 x/y/z/roll/pitch/yaw covariance."""
    a, b, c, d = est.cov_ne_m2
    full = [[0.0] * 6 for _ in range(6)]
    full[0][0], full[0][1], full[1][1] = a, 0.5 * (b + c), d
    full[2][2] = est.sigma_down_m**2
    for i in range(3, 6):
        full[i][i] = ANGLE_VARIANCE_UNKNOWN_RAD2
    out = [full[i][j] for i in range(6) for j in range(i, 6)]
    if not all(math.isfinite(v) for v in out):
        return [math.nan] + [0.0] * 20  # NaN first element = covariance unknown
    return out


def vision_position_estimate(
    est: PositionEstimate, origin: GeoOrigin, attitude: VehicleAttitude | None
) -> mavlink2.MAVLink_vision_position_estimate_message:
    """VISION_POSITION_ESTIMATE (102): NED metres from the EKF origin, usec = validity time (host us)."""
    north, east, down = ned_from_origin(est.lat_deg, est.lon_deg, est.alt_m, origin)
    roll, pitch, yaw = (attitude.roll_rad, attitude.pitch_rad, attitude.yaw_rad) if attitude else (0.0, 0.0, 0.0)
    return mavlink2.MAVLink_vision_position_estimate_message(
        usec=est.t_ns // 1000,
        x=north,
        y=east,
        z=down,
        roll=roll,
        pitch=pitch,
        yaw=yaw,
        covariance=vpe_covariance(est),
        reset_counter=est.reset_counter % 256,
    )


def vision_speed_estimate(est: PositionEstimate) -> mavlink2.MAVLink_vision_speed_estimate_message:
    """VISION_SPEED_ESTIMATE: NED m/s, 3x3 row-major covariance (NaN first element = unknown)."""
    var = est.sigma_vel_m_s**2
    cov = [var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, var] if math.isfinite(var) else [math.nan] + [0.0] * 8
    vn, ve, vd = est.vel_ned_m_s
    return mavlink2.MAVLink_vision_speed_estimate_message(
        usec=est.t_ns // 1000, x=vn, y=ve, z=vd, covariance=cov, reset_counter=est.reset_counter % 256
    )


def global_position_sensor(
    est: PositionEstimate,
    *,
    target_system: int,
    sensor_id: int,
    time_usec: int,
    processing_time_us: int,
    primary: bool,
) -> mavlink2.MAVLink_global_position_sensor_message:
    """GLOBAL_POSITION_SENSOR (296), source VISION, for PX4's auxiliary global position (EKF2_AGP*).

    ``alt_ellipsoid`` is NaN (we know MSL only; the field says "preferred if available"),
    eph/epv are one-sigma metres.
    """
    flags = 0 if fix_is_usable(est) else mavlink2.GLOBAL_POSITION_UNHEALTHY
    eph, epv = _accuracies_m(est)
    if primary:
        flags |= mavlink2.GLOBAL_POSITION_PRIMARY
    return mavlink2.MAVLink_global_position_sensor_message(
        target_system=target_system,
        target_component=0,
        id=sensor_id,
        time_usec=max(0, time_usec),
        processing_time=min(UINT32_MAX, max(0, processing_time_us)),
        source=mavlink2.GLOBAL_POSITION_SRC_VISION,
        flags=flags,
        lat=deg_e7(est.lat_deg),
        lon=deg_e7(est.lon_deg),
        alt_ellipsoid=math.nan,
        alt=est.alt_m,
        eph=eph,
        epv=epv,
    )


def external_position_estimate(
    est: PositionEstimate,
    *,
    target_system: int,
    target_component: int,
    transmit_time_s: float,
    processing_time_s: float,
) -> mavlink2.MAVLink_command_int_message:
    """MAV_CMD_EXTERNAL_POSITION_ESTIMATE (43003) as COMMAND_INT: a one-shot landmark fix.

    Accuracy is never NaN here (NaN once crashed ArduPilot SITL); altitude is NaN as the spec asks.
    """
    return mavlink2.MAVLink_command_int_message(
        target_system=target_system,
        target_component=target_component,
        frame=mavlink2.MAV_FRAME_GLOBAL,
        command=mavlink2.MAV_CMD_EXTERNAL_POSITION_ESTIMATE,
        current=0,
        autocontinue=0,
        param1=transmit_time_s,
        param2=processing_time_s,
        param3=_accuracies_m(est)[0],
        param4=math.nan,
        x=deg_e7(est.lat_deg),
        y=deg_e7(est.lon_deg),
        z=math.nan,
    )

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from geographiclib.geodesic import Geodesic
from hypothesis import given
from hypothesis import strategies as st

from pbvs_companion.fc import encoders as enc
from pbvs_companion.fc.codec import MavCodec, mavlink2
from pbvs_companion.messages import GnssReport, PositionEstimate, VehicleAttitude

ORIGIN = enc.GeoOrigin(-35.363261, 149.165230, 584.0)


def est(**kw) -> PositionEstimate:
    base = PositionEstimate(
        t_ns=5_000_000_000,
        lat_deg=-35.3632,
        lon_deg=149.1653,
        alt_m=590.5,
        vel_ned_m_s=(1.5, -0.5, 0.2),
        cov_ne_m2=(0.81, 0.0, 0.0, 0.25),
        sigma_down_m=1.2,
        sigma_vel_m_s=0.3,
        reset_counter=3,
        healthy=True,
    )
    return replace(base, **kw)


def roundtrip(msg):
    """Encode and decode through the real codec so the wire units are what is checked."""
    return MavCodec(2, 1).feed(MavCodec(1, 191).encode(msg))[0]


def test_gps_input_fields_and_units():
    e = est()
    m = roundtrip(enc.gps_input(e, gps_id=1, time_week=2295, time_week_ms=86_418_000, time_usec=1_704_067_200_000_000))
    assert m.get_type() == "GPS_INPUT"
    assert (m.lat, m.lon) == (-353632000, 1491653000)  # degE7
    assert m.alt == pytest.approx(590.5)  # metres
    assert (m.time_week, m.time_week_ms) == (2295, 86_418_000)
    assert m.fix_type == 3
    assert m.gps_id == 1
    assert m.yaw == 0
    assert m.horiz_accuracy == pytest.approx(0.9)  # sqrt of the worst-axis variance
    assert m.vert_accuracy == pytest.approx(1.2)
    assert m.hdop == pytest.approx(0.9)  # horiz_accuracy / uere (1 m)
    assert (m.vn, m.ve, m.vd) == pytest.approx((1.5, -0.5, 0.2))
    assert m.speed_accuracy == pytest.approx(0.3)
    assert m.satellites_visible == 10
    assert m.ignore_flags == 0


def test_gps_input_unhealthy_is_no_fix():
    m = enc.gps_input(est(healthy=False), gps_id=0, time_week=0, time_week_ms=0, time_usec=0)
    assert m.fix_type == mavlink2.GPS_FIX_TYPE_NO_FIX
    assert m.satellites_visible == 0


def test_gps_input_unknowns_set_ignore_flags_never_nan():
    m = enc.gps_input(
        est(vel_ned_m_s=(math.nan, math.nan, math.nan), sigma_down_m=math.nan, sigma_vel_m_s=math.nan),
        gps_id=1, time_week=1, time_week_ms=1, time_usec=0,
    )  # fmt: skip
    want = enc.IGNORE_VEL_HORIZ | enc.IGNORE_VEL_VERT | enc.IGNORE_SPEED_ACC | enc.IGNORE_VERT_ACC | enc.IGNORE_VDOP
    assert m.ignore_flags == want
    assert m.ignore_flags & enc.IGNORE_HORIZ_ACC == 0
    assert all(math.isfinite(v) for v in (m.vn, m.vd, m.vert_accuracy, m.vdop, m.hdop))
    bad_cov = enc.gps_input(est(cov_ne_m2=(math.nan, 0, 0, 1)), gps_id=1, time_week=1, time_week_ms=1, time_usec=0)
    assert bad_cov.fix_type == 1
    assert bad_cov.horiz_accuracy == enc.UNKNOWN_ACCURACY_M


@given(st.floats(0.01, 100.0), st.floats(0.01, 100.0), st.floats(-0.99, 0.99))
def test_horizontal_accuracy_is_worst_axis(sn: float, se: float, rho: float):
    c = rho * sn * se
    h = enc.horizontal_accuracy_m(est(cov_ne_m2=(sn * sn, c, c, se * se)))
    assert h >= max(sn, se) - 1e-9
    assert h <= math.hypot(sn, se) + 1e-9


def test_hdop_mapping_crosses_ekf3_gates_at_documented_accuracies():
    for acc, ok_align, ok_arm in ((1.3, True, True), (2.0, True, False), (3.0, False, False)):
        m = enc.gps_input(
            est(cov_ne_m2=(acc * acc, 0, 0, acc * acc)), gps_id=1, time_week=1, time_week_ms=1, time_usec=0
        )
        assert (m.hdop <= 2.5) == ok_align
        assert (m.hdop * 100 <= 140) == ok_arm


@given(st.floats(0, 360), st.floats(0, 2000))
def test_ned_from_origin_matches_geodesic(az_deg: float, dist_m: float):
    g = Geodesic.WGS84.Direct(ORIGIN.lat_deg, ORIGIN.lon_deg, az_deg, dist_m)
    n, e, d = enc.ned_from_origin(g["lat2"], g["lon2"], ORIGIN.alt_m - 3.0, ORIGIN)
    # The EKF's flat-earth frame departs from the geodesic by O(s^2 / R): 0.3 m at 2 km.
    tol = 0.02 + dist_m * 1e-4 + dist_m**2 / 6.371e6
    assert n == pytest.approx(dist_m * math.cos(math.radians(az_deg)), abs=tol)
    assert e == pytest.approx(dist_m * math.sin(math.radians(az_deg)), abs=tol)
    assert d == pytest.approx(3.0)


@given(st.floats(-500, 500), st.floats(-500, 500))
def test_offset_position_inverts_ned(dn: float, de: float):
    lat, lon = enc.offset_position(ORIGIN.lat_deg, ORIGIN.lon_deg, dn, de)
    n, e, _ = enc.ned_from_origin(lat, lon, ORIGIN.alt_m, enc.GeoOrigin(ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0))
    assert (n, e) == pytest.approx((dn, de), abs=0.01)


def test_vision_position_estimate_fields():
    e = est(cov_ne_m2=(0.81, 0.1, 0.1, 0.25))
    att = VehicleAttitude(0, 0.01, -0.02, 1.0)
    m = roundtrip(enc.vision_position_estimate(e, ORIGIN, att))
    n, east, d = enc.ned_from_origin(e.lat_deg, e.lon_deg, e.alt_m, ORIGIN)
    assert (m.x, m.y, m.z) == pytest.approx((n, east, d), abs=1e-3)
    assert m.z == pytest.approx(-6.5, abs=1e-3)  # 6.5 m above the origin is negative down
    assert m.usec == 5_000_000
    assert m.reset_counter == 3
    assert (m.roll, m.pitch, m.yaw) == pytest.approx((0.01, -0.02, 1.0))
    cov = list(m.covariance)
    assert len(cov) == 21
    # Upper triangle row-major: xx=0, xy=1, yy=6, zz=11, roll=15, pitch=18, yaw=20.
    assert cov[0] == pytest.approx(0.81)
    assert cov[1] == pytest.approx(0.1)
    assert cov[6] == pytest.approx(0.25)
    assert cov[11] == pytest.approx(1.44)
    assert cov[15] == cov[18] == cov[20] == pytest.approx(enc.ANGLE_VARIANCE_UNKNOWN_RAD2)
    unknown = enc.vpe_covariance(est(sigma_down_m=math.nan))
    assert math.isnan(unknown[0])


def test_vision_speed_estimate_fields():
    m = roundtrip(enc.vision_speed_estimate(est()))
    assert (m.x, m.y, m.z) == pytest.approx((1.5, -0.5, 0.2))
    assert list(m.covariance) == pytest.approx([0.09, 0, 0, 0, 0.09, 0, 0, 0, 0.09])
    assert m.reset_counter == 3


def test_global_position_sensor_fields():
    m = roundtrip(
        enc.global_position_sensor(
            est(), target_system=1, sensor_id=4, time_usec=123, processing_time_us=45_000, primary=True
        )
    )
    assert m.get_type() == "GLOBAL_POSITION_SENSOR"
    assert m.source == mavlink2.GLOBAL_POSITION_SRC_VISION
    assert m.flags == mavlink2.GLOBAL_POSITION_PRIMARY
    assert (m.lat, m.lon) == (-353632000, 1491653000)
    assert m.alt == pytest.approx(590.5)
    assert math.isnan(m.alt_ellipsoid)
    assert (m.eph, m.epv) == pytest.approx((0.9, 1.2))
    assert (m.id, m.processing_time, m.time_usec) == (4, 45_000, 123)
    sick = enc.global_position_sensor(
        est(healthy=False), target_system=1, sensor_id=0, time_usec=0, processing_time_us=0, primary=False
    )
    assert sick.flags == mavlink2.GLOBAL_POSITION_UNHEALTHY


def test_external_position_estimate_never_nan_accuracy():
    m = roundtrip(
        enc.external_position_estimate(
            est(cov_ne_m2=(math.inf, 0, 0, 1)),
            target_system=1,
            target_component=1,
            transmit_time_s=1.0,
            processing_time_s=0.05,
        )
    )
    assert m.command == mavlink2.MAV_CMD_EXTERNAL_POSITION_ESTIMATE
    assert m.param3 == enc.UNKNOWN_ACCURACY_M
    assert (m.x, m.y) == (-353632000, 1491653000)
    assert math.isnan(m.z)


def test_freshness():
    e = est()
    assert enc.is_fresh(e, e.t_ns + 249_000_000, 250.0)
    assert not enc.is_fresh(e, e.t_ns + 251_000_000, 250.0)


def test_shift_estimate_moves_and_adds_rate():
    moved = enc.shift_estimate(est(), 3.0, -4.0, 0.5, 0.25)
    n, e, _ = enc.ned_from_origin(moved.lat_deg, moved.lon_deg, 0.0, enc.GeoOrigin(est().lat_deg, est().lon_deg, 0.0))
    assert (n, e) == pytest.approx((3.0, -4.0), abs=1e-3)
    assert moved.vel_ned_m_s == pytest.approx((2.0, -0.25, 0.2))


def _report(**kw) -> GnssReport:
    base = GnssReport(
        t_ns=7_000_000_000,
        fix_type=3,
        hdop=0.9,
        h_acc_m=0.7,
        satellites=12,
        lat_deg=-35.36,
        lon_deg=149.16,
        alt_m=584.2,
    )
    return replace(base, **kw)


def test_gnss_passthrough_carries_the_receivers_own_quality():
    report = _report()
    e = enc.gnss_estimate(report, vel_ne_m_s=(1.0, -2.0), v_acc_m=1.1)
    assert e.healthy
    assert e.cov_ne_m2 == pytest.approx((0.49, 0.0, 0.0, 0.49))
    m = roundtrip(enc.gps_input(e, gps_id=1, time_week=0, time_week_ms=0, time_usec=0, uere_m=1.0, receiver=report))
    assert (m.fix_type, m.satellites_visible) == (3, 12)
    assert m.hdop == pytest.approx(0.9)  # the receiver's HDOP, not horiz_accuracy / uere_m
    assert m.horiz_accuracy == pytest.approx(0.7)
    assert m.vert_accuracy == pytest.approx(1.1)
    assert (m.vn, m.ve) == pytest.approx((1.0, -2.0))
    assert m.ignore_flags & enc.IGNORE_VEL_VERT  # GPS_RAW_INT has no vertical speed
    assert m.ignore_flags & enc.IGNORE_SPEED_ACC
    assert m.alt == pytest.approx(584.2)
    rtk = _report(fix_type=6)
    m = enc.gps_input(enc.gnss_estimate(rtk), gps_id=1, time_week=0, time_week_ms=0, time_usec=0, receiver=rtk)
    assert m.fix_type == 6  # passed on as the receiver said


def test_gnss_passthrough_without_a_3d_fix_or_accuracy_is_no_fix():
    for report in (_report(fix_type=2), _report(h_acc_m=math.nan, hdop=math.nan)):
        e = enc.gnss_estimate(report)
        assert not e.healthy
        m = enc.gps_input(e, gps_id=1, time_week=0, time_week_ms=0, time_usec=0, receiver=report)
        assert (m.fix_type, m.satellites_visible) == (enc.GPS_FIX_TYPE_NO_FIX, 0)
    # h_acc unknown: HDOP x uere_m stands in for the 1-sigma
    e = enc.gnss_estimate(_report(h_acc_m=math.nan, hdop=1.5), uere_m=2.0)
    assert e.healthy
    assert e.cov_ne_m2[0] == pytest.approx(9.0)

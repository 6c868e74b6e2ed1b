"""The estimation chain the daemon and replay share, and replay's config and reference handling."""

from __future__ import annotations

import dataclasses
import datetime as dt
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pbvs_companion.config import parse_config
from pbvs_companion.daemon.app import Daemon, intrinsics_from_config, site_declination_rad
from pbvs_companion.errors import ConfigError, InputError
from pbvs_companion.estimation.chain import EstimationPipeline, FixResult
from pbvs_companion.messages import Detection, GnssReport, VehicleVelocity
from pbvs_companion.model.camera import project_point
from pbvs_companion.model.declination import magnetic_field_ned_ut
from pbvs_companion.model.geodesy import offset_ne_to_geodetic
from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.replay import _interp, ignored_keys, replay_config
from pbvs_companion.sim.fixtures import BaroSimConfig, BaroSimulator, ImuSimConfig, ImuSimulator

LAT, LON, ALT = 26.054807, 119.198058, 10.0
DATE = dt.date(2026, 1, 1)
CAM_NED = np.array([-8.0, -6.0, -5.0])  # the camera, from the landmark
RATE_HZ = 200


def _config(**estimation) -> dict:
    return {
        "version": 1,
        "site": {
            "landmarks": [{"lat_deg": LAT, "lon_deg": LON, "alt_m": ALT, "marker_id": 3}],
            "declination": {"source": "wmm", "date": DATE.isoformat()},
        },
        "estimation": estimation,
    }


def _pipeline(data: dict) -> EstimationPipeline:
    config = parse_config(data)
    return EstimationPipeline(config, intrinsics_from_config(config), site_declination_rad(config))


def _fly(
    pipeline: EstimationPipeline,
    *,
    t_end_s: float = 12.0,
    engaged: bool = False,
    marker_id: int = 3,
    fc_velocity_m_s: tuple[float, float, float] | None = None,
):
    """A camera hovering 5 m above and 10 m from the landmark, looking at it; detections from 8 s."""
    to_landmark = -CAM_NED
    tilt = math.atan2(math.hypot(to_landmark[0], to_landmark[1]), to_landmark[2])
    azimuth = math.atan2(to_landmark[1], to_landmark[0])
    R_nc = camera_to_ned(0.01, tilt + 0.02, azimuth - 0.03)  # the landmark a little off the axis
    imu = ImuSimulator(
        ImuSimConfig(mag_field_ned_ut=magnetic_field_ned_ut(LAT, LON, DATE), gyro_bias_rad_s=(0.002, -0.001, 0.0)),
        lambda _t: R_nc,
    )
    baro = BaroSimulator(BaroSimConfig(qnh_pa=101_325.0, drift_m_per_s=0.0, noise_m=0.05))
    cam_lat, cam_lon = offset_ne_to_geodetic(LAT, LON, float(CAM_NED[0]), float(CAM_NED[1]))
    cam_alt = ALT - float(CAM_NED[2])
    u, v = project_point(R_nc.T @ to_landmark, pipeline.intrinsics)
    results: list[FixResult | None] = []
    for i in range(round(t_end_s * RATE_HZ)):
        t_s = i / RATE_HZ
        t_ns = round(t_s * 1e9)
        pipeline.on_imu(imu.sample(t_s))
        if i % 4 == 0:
            pipeline.on_baro(baro.sample(t_s, cam_alt))
        if fc_velocity_m_s is not None and i % 20 == 0:
            pipeline.on_vehicle_velocity(VehicleVelocity(t_ns, fc_velocity_m_s))
        if i % 40 == 0:
            report = GnssReport(t_ns, 3, 0.8, 1.0, 14, cam_lat, cam_lon, cam_alt)
            pipeline.on_gnss(report, engaged=engaged)
        if i % 20 == 0 and t_s >= 8.0:
            detection = Detection(t_ns, (u, v), (), marker_id, 1.0, "aruco")
            landmark = pipeline.landmark_for(detection)
            if landmark is not None:
                results.append(pipeline.on_detection(detection, landmark))
    return results


def test_the_chain_turns_samples_and_detections_into_accurate_fixes() -> None:
    pipeline = _pipeline(_config())
    results = _fly(pipeline)
    fixes = [r for r in results if r is not None]
    assert len(fixes) == len(results) == 40
    assert all(r.accepted for r in fixes)
    errors = [math.hypot(r.fix.north_m - CAM_NED[0], r.fix.east_m - CAM_NED[1]) for r in fixes]
    assert max(errors) < 0.15, errors  # measured 0.06 m
    assert all(r.estimate is not None and r.estimate.t_ns == r.fix.t_ns for r in fixes)
    assert pipeline.counters.fixes == pipeline.counters.fixes_accepted == 40


def test_the_same_inputs_give_the_same_fixes() -> None:
    """What replay relies on: nothing in the chain depends on anything but its inputs."""
    first = _fly(_pipeline(_config()), t_end_s=9.0)
    second = _fly(_pipeline(_config()), t_end_s=9.0)
    assert first
    assert first == second


def test_a_changed_config_changes_the_fixes() -> None:
    base = _fly(_pipeline(_config()), t_end_s=9.0)
    changed = _fly(_pipeline(_config(filter={"accel_psd_m2_s3": 20.0})), t_end_s=9.0)
    assert [r.fix for r in base] == [r.fix for r in changed]  # the filter comes after the fix
    assert [r.estimate for r in base] != [r.estimate for r in changed]


def test_gnss_while_engaged_does_not_reference_the_height() -> None:
    pipeline = _pipeline(_config())
    results = _fly(pipeline, t_end_s=9.0, engaged=True)
    assert results
    assert all(r is None for r in results)
    assert pipeline.counters.no_height == len(results)


def test_a_marker_not_surveyed_is_counted_and_not_fixed() -> None:
    pipeline = _pipeline(_config())
    assert _fly(pipeline, t_end_s=9.0, marker_id=9) == []
    assert pipeline.counters.unknown_marker == 10


def test_the_daemon_runs_the_pipeline_with_its_counters(tmp_path) -> None:
    data = _config()
    data["daemon"] = {"status_file": str(tmp_path / "status.json")}
    daemon = Daemon(parse_config(data))
    assert daemon.attitude is daemon.pipeline.attitude
    assert daemon.height is daemon.pipeline.height
    assert daemon.filter is daemon.pipeline.filter
    assert daemon.pipeline.counters is daemon.counters
    assert {f.name for f in dataclasses.fields(daemon.pipeline.counters)} >= {"fixes", "frames", "range_fused"}


# --- replay's config and reference -----------------------------------------------------------


def test_replay_config_reads_a_run_recordings_toml_and_merges_the_override() -> None:
    toml = f"version = 1\n[[site.landmarks]]\nmarker_id = 3\nlat_deg = {LAT}\nlon_deg = {LON}\nalt_m = {ALT}\n"
    wall_ns = round(dt.datetime(2026, 6, 1, 12, tzinfo=dt.UTC).timestamp() * 1e9)
    header = {"kind": "header", "config": toml, "wall_ns": wall_ns}
    config = replay_config(header)
    assert config.site.landmarks[0].alt_m == ALT
    # The daemon took "today" for the WMM: replay takes the day of the flight.
    assert config.site.declination.date == dt.date(2026, 6, 1)
    tuned = replay_config(header, {"estimation": {"filter": {"coast_limit_s": 2.5}}})
    assert tuned.estimation.filter.coast_limit_s == 2.5
    assert tuned.site == config.site
    fixed = replay_config(header, {"site": {"declination": {"source": "fixed", "fixed_deg": -4.0}}})
    assert fixed.site.declination.source == "fixed"
    assert fixed.site.declination.date is None


def test_replay_config_rejects_what_it_cannot_use() -> None:
    with pytest.raises(InputError, match="no daemon config"):
        replay_config({"kind": "header"})
    with pytest.raises(InputError, match="not valid TOML"):
        replay_config({"kind": "header", "config": "[site"})
    with pytest.raises(ConfigError):
        replay_config({"kind": "header", "config": _config()}, {"estimation": {"filter": {"nope": 1}}})


def test_reference_interpolation_leaves_gaps_and_far_ends_unscored() -> None:
    t_ref = np.array([0.0, 1.0, 2.0, 5.0])
    x_ref = np.array([0.0, 10.0, 20.0, 50.0])
    t = np.array([-2.0, -0.5, 0.5, 1.5, 3.0, 5.1, 7.0])
    out = _interp(t, t_ref, x_ref, max_gap_s=1.5)
    np.testing.assert_allclose(out[[1, 2, 3, 5]], [-5.0, 5.0, 15.0, 51.0])
    assert np.isnan(out[[0, 4, 6]]).all()


def test_keys_replay_cannot_rerun_are_named() -> None:
    override = {
        "version": 1,
        "estimation": {"filter": {"accel_psd_m2_s3": 1.0}},
        "vision": {"center_sigma_px": 0.5, "detector": "aruco"},
        "servo": {"gain": 2.0},
        "fc": {"gnss": {"hdop_release": 2.0}, "endpoint": "udp:1.2.3.4:5"},
    }
    assert ignored_keys(override) == ["vision.detector", "servo", "fc.endpoint"]


def test_truth_with_rates_is_interpolated_cubically() -> None:
    t_ref = np.arange(0.0, 1.0001, 0.05)
    t = np.array([0.013, 0.4999, 0.77, 1.02])
    out = _interp(t, t_ref, t_ref**3, 0.2, v_ref=3.0 * t_ref**2)
    np.testing.assert_allclose(out[:3], t[:3] ** 3, atol=1e-12)  # a cubic is reproduced exactly
    assert out[3] == pytest.approx(1.0 + 3.0 * 0.02)  # past the end, along the last rate
    linear = _interp(t, t_ref, t_ref**3, 0.2)
    assert np.max(np.abs(linear[:3] - t[:3] ** 3)) > 1e-4


_MS = 1_000_000


# The FC velocity the pipeline hands the position filter: interpolated to the fix, never extrapolated.
@given(st.floats(-3.0, 3.0), st.floats(-2.0, 2.0), st.integers(0, 99))
def test_a_linear_velocity_is_interpolated_exactly(v0: float, accel: float, at_ms: int) -> None:
    pipeline = _pipeline(_config())
    for k in range(5):
        t_s = 0.1 * k
        pipeline.on_vehicle_velocity(VehicleVelocity(round(t_s * 1e9), (v0 + accel * t_s, -v0, 0.5)))
    t_ns = 200 * _MS + at_ms * _MS
    v = pipeline.velocity_at(t_ns)
    assert v is not None
    np.testing.assert_allclose(v, [v0 + accel * t_ns * 1e-9, -v0, 0.5], atol=1e-9)


def test_no_velocity_past_the_last_sample_before_it_or_across_a_gap() -> None:
    pipeline = _pipeline(_config(filter={"velocity_max_gap_s": 0.25}))
    for t_ms in (0, 100, 200, 600, 700):
        pipeline.on_vehicle_velocity(VehicleVelocity(t_ms * _MS, (1.0, 0.0, 0.0)))
    assert pipeline.velocity_at(710 * _MS) is not None  # fresh enough to stand for now
    assert pipeline.velocity_at(750 * _MS) is None  # would be extrapolated
    assert pipeline.velocity_at(-10 * _MS) is None
    assert pipeline.velocity_at(400 * _MS) is None  # 200 -> 600 ms: a gap
    assert pipeline.velocity_at(650 * _MS) is not None


def test_every_live_barometer_sample_gets_the_fcs_speed_for_the_wash() -> None:
    """The FC's velocity comes at 5 Hz and the barometer at 50, each sample newer than the newest
    velocity: the wash needs the speed at every one (a 0 there made its state learn 0)."""
    pipeline = _pipeline(_config())
    speeds: list[tuple[int, float]] = []
    pipeline.height.update_baro = lambda sample, speed=0.0: speeds.append((sample.t_ns, speed))  # type: ignore[method-assign]
    baro = BaroSimulator(BaroSimConfig(qnh_pa=101_325.0, drift_m_per_s=0.0, noise_m=0.05))
    for t_ms in range(0, 2000, 20):  # accelerating north at 0.5 m/s^2 from 1 m/s, east at 1 m/s
        if t_ms % 200 == 0:
            pipeline.on_vehicle_velocity(VehicleVelocity(t_ms * _MS, (1.0 + 0.5e-3 * t_ms, 1.0, 0.3)))
        pipeline.on_baro(dataclasses.replace(baro.sample(t_ms / 1000.0, 15.0), t_ns=t_ms * _MS + 5 * _MS))
    late = [(t, s) for t, s in speeds if t > 200 * _MS]
    assert len(late) == 90
    for t_ns, speed in late:
        assert speed == pytest.approx(math.hypot(1.0 + 0.5e-3 * t_ns / _MS, 1.0), abs=1e-9)
    # No speed: one velocity, 25 ms old, is not carried on; nor the newest beyond velocity_max_gap_s.
    assert speeds[1] == (25 * _MS, None)
    assert pipeline.horizontal_speed_for_baro(1800 * _MS + 260 * _MS) is None


def test_a_rolling_shutter_reads_the_fcs_velocity_for_the_cameras_travel() -> None:
    """A frame is processed after the newest FC velocity: it is carried on to the frame's time and
    turned into the camera's axes; without one the aircraft's speed is its sigma."""
    pipeline = _pipeline(_config(landmark_attitude={"rolling_shutter_ms": 20.0, "readout_speed_sigma_m_s": 2.5}))
    R_nc = camera_to_ned(0.1, 1.0, 0.7)
    assert pipeline._readout_velocity(R_nc, 150 * _MS) == (pytest.approx(np.zeros(3)), 2.5)  # no velocity yet
    for t_ms in (0, 100):
        pipeline.on_vehicle_velocity(VehicleVelocity(t_ms * _MS, (1.0 + 0.01 * t_ms, -1.0, 0.2)))
    velocity, sigma = pipeline._readout_velocity(R_nc, 180 * _MS)
    np.testing.assert_allclose(R_nc @ velocity, [2.8, -1.0, 0.2], atol=1e-9)  # accelerating at 10 m/s^2
    assert sigma == pipeline.config.estimation.filter.velocity_sigma_m_s
    global_shutter = _pipeline(_config())
    assert global_shutter._readout_velocity(R_nc, 50 * _MS) is None


def test_garbage_and_out_of_order_velocities_are_ignored() -> None:
    pipeline = _pipeline(_config())
    pipeline.on_vehicle_velocity(VehicleVelocity(100 * _MS, (1.0, 0.0, 0.0)))
    pipeline.on_vehicle_velocity(VehicleVelocity(200 * _MS, (float("nan"), 0.0, 0.0)))
    pipeline.on_vehicle_velocity(VehicleVelocity(50 * _MS, (9.0, 9.0, 9.0)))
    pipeline.on_vehicle_velocity(VehicleVelocity(200 * _MS, (3.0, 0.0, 0.0)))
    assert pipeline.velocity_at(150 * _MS) == pytest.approx([2.0, 0.0, 0.0])


def test_the_fc_velocity_is_fused_with_the_fixes_and_counted() -> None:
    # These fixes are metres wide (GNSS-referenced height): the filter is started knowing its
    # velocity to 0.5 m/s, else it would not fuse an outside one before the fixes taught it that.
    known = {"initial_velocity_sigma_m_s": 0.5}
    hover = _pipeline(_config(filter=known))
    _fly(hover, t_end_s=10.0, fc_velocity_m_s=(0.0, 0.0, 0.0))
    assert hover.counters.fixes_accepted == 20
    assert hover.counters.velocity_fused == 19  # every fix but the first (it initialises)
    assert hover.counters.velocity_rejected == hover.counters.no_velocity == 0
    wrong = _pipeline(_config(filter=known))
    _fly(wrong, t_end_s=10.0, fc_velocity_m_s=(6.0, 0.0, 0.0))  # the camera hovers: 6 m/s is a lie
    assert wrong.counters.velocity_rejected >= 1  # then the filter is unsure again and waits
    assert wrong.counters.velocity_fused == 0
    assert wrong.counters.fixes_accepted == 20  # the lie cost no fix
    alone = _pipeline(_config())
    _fly(alone, t_end_s=10.0)
    assert alone.counters.no_velocity == alone.counters.fixes > 0
    off = _pipeline(_config(filter={"velocity_aiding": "off"}))
    _fly(off, t_end_s=10.0, fc_velocity_m_s=(0.0, 0.0, 0.0))
    assert off.counters.velocity_fused == off.counters.no_velocity == 0


@pytest.mark.xfail(
    strict=True,
    reason="known weakness: right after initialisation the filter's velocity is 3 m/s uncertain, so "
    "the gate takes a 6 m/s lie, and the filter then rejects 13 of 20 fixes (see docs/estimation.md)",
)
def test_a_lying_fc_velocity_right_after_initialisation_costs_no_fix() -> None:
    pipeline = _pipeline(_config())
    _fly(pipeline, t_end_s=10.0, fc_velocity_m_s=(6.0, 0.0, 0.0))
    assert pipeline.counters.velocity_fused == 0
    assert pipeline.counters.fixes_accepted == 20


def test_a_refined_boards_size_uncertainty_sets_its_range_sigma(monkeypatch) -> None:
    # A board refined through a smear: its range is as sure as its measured size, not as sure as
    # the fit of its four (homography-exact) corners says.
    pipeline = _pipeline(_config())
    _fly(pipeline, t_end_s=8.5)
    offered: list[tuple[float, float]] = []
    real = pipeline.height.update_pnp_range

    def spy(t_ns: int, range_m: float, sigma_range_m: float, ray_down_cosine: float, **kw: float) -> bool:
        offered.append((range_m, sigma_range_m))
        return real(t_ns, range_m, sigma_range_m, ray_down_cosine, **kw)

    monkeypatch.setattr(pipeline.height, "update_pnp_range", spy)
    to_landmark = -CAM_NED
    tilt = math.atan2(math.hypot(to_landmark[0], to_landmark[1]), to_landmark[2])
    R_nc = camera_to_ned(0.01, tilt + 0.02, math.atan2(to_landmark[1], to_landmark[0]) - 0.03)
    half = 0.5  # the 1 m marker
    corners = [
        project_point(R_nc.T @ (to_landmark + np.array([dn, de, 0.0])), pipeline.intrinsics)
        for dn, de in ((half, -half), (half, half), (-half, half), (-half, -half))
    ]
    center = project_point(R_nc.T @ to_landmark, pipeline.intrinsics)
    t_ns = round(8.5 * 1e9)
    for size_sigma_rel in (None, 0.02):
        detection = Detection(t_ns, center, tuple(corners), 3, 1.0, "aruco", size_sigma_rel=size_sigma_rel)
        landmark = pipeline.landmark_for(detection)
        assert landmark is not None
        pipeline.on_detection(detection, landmark)
    assert len(offered) == 2
    (range_fit, sigma_fit), (range_refined, sigma_refined) = offered
    assert range_fit == pytest.approx(float(np.linalg.norm(CAM_NED)), rel=0.01)
    assert range_refined == range_fit
    assert sigma_refined >= 0.02 * range_refined
    assert sigma_fit < 0.5 * sigma_refined


def test_a_centre_found_through_a_smear_is_less_sure_than_a_detected_one() -> None:
    pipeline = _pipeline(_config() | {"vision": {"center_sigma_px": 0.3, "template_sigma_px": 1.2}})
    corners = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
    detected = Detection(0, (0.5, 0.5), corners, 3, 1.0, "chessboard")
    matched = dataclasses.replace(detected, detector="chessboard+template")
    refined = dataclasses.replace(detected, size_sigma_rel=0.005)  # a match whose corners were refined
    assert pipeline.center_sigma_px(detected) == 0.3
    assert pipeline.center_sigma_px(matched) == 1.2
    assert pipeline.center_sigma_px(refined) == 1.2


def test_joints_fc_composes_the_fc_attitude_with_the_gimbal_and_moves_the_fc_barometer_to_the_camera():
    from pbvs_companion.estimation.fc_attitude import FcAttitudeEstimator
    from pbvs_companion.messages import BaroSample, GimbalAttitude, VehicleAttitude, VehicleQuaternion
    from pbvs_companion.model.atmosphere import altitude_pressure_pa, pressure_altitude_m

    data = _config(attitude={"mode": "joints_fc"})
    data["camera"] = {"lever_arm_body_m": [0.1, 0.0, 0.5]}  # the camera half a metre below the FC
    pipeline = _pipeline(data)
    assert isinstance(pipeline.attitude, FcAttitudeEstimator)
    half = math.sqrt(0.5)
    pipeline.on_vehicle_quaternion(VehicleQuaternion(0, (half, 0.0, 0.0, half)))  # heading east
    pipeline.on_gimbal_attitude(GimbalAttitude(10_000_000, 0.0, -0.5, 0.25))
    pipeline.on_vehicle_quaternion(VehicleQuaternion(20_000_000, (half, 0.0, 0.0, half)))
    att = pipeline.attitude.history.attitude_at(10_000_000)
    assert att is not None
    assert att.azimuth_rad == pytest.approx(math.pi / 2 + 0.25, abs=1e-9)
    seen = []
    pipeline.height.update_baro = lambda sample, *_: seen.append(sample)  # type: ignore[method-assign]
    pipeline.on_vehicle_attitude(VehicleAttitude(0, 0.0, 0.0, math.pi / 2))
    pipeline.on_fc_baro(BaroSample(0, altitude_pressure_pa(20.0), 20.0))
    assert pressure_altitude_m(seen[0].pressure_pa) == pytest.approx(19.5, abs=1e-6)


def test_without_an_imu_the_joints_fc_samples_move_the_landmark_correction_on():
    # A SIYI or MAVLink gimbal sends no IMU samples: out of view, the landmark's azimuth correction
    # must still give way to the FC's heading sigma (it stayed at its last view's for good).
    from pbvs_companion.estimation.landmark_azimuth import LandmarkAttitude
    from pbvs_companion.messages import GimbalAttitude, VehicleQuaternion

    pipeline = _pipeline(_config(attitude={"mode": "joints_fc"}))
    f = pipeline.landmark_attitude
    assert f is not None
    ms = 1_000_000
    for i in range(6):
        pipeline.on_vehicle_quaternion(VehicleQuaternion(i * 20 * ms, (1.0, 0.0, 0.0, 0.0)))
        pipeline.on_gimbal_attitude(GimbalAttitude(i * 20 * ms + 10 * ms, 0.0, -0.6, 0.0))
    history = pipeline.attitude.history
    R, sigmas = history.raw_attitude_at(50 * ms)
    view = LandmarkAttitude(50 * ms, R, np.eye(3) * math.radians(0.05) ** 2, 0.2)
    assert f.update(view, R, sigmas[0], sigmas[1], np.zeros(3))
    just_after = history.attitude_at(50 * ms).sigma_azimuth_rad
    assert just_after < 0.2 * sigmas[1]
    t_s = 0.1
    while t_s < 180.0:  # three minutes out of view, FC and gimbal at 5 Hz
        t_ns = round(t_s * 1e9)
        pipeline.on_vehicle_quaternion(VehicleQuaternion(t_ns, (1.0, 0.0, 0.0, 0.0)))
        pipeline.on_gimbal_attitude(GimbalAttitude(t_ns - 10 * ms, 0.0, -0.6, 0.0))
        t_s += 0.2
    later = history.attitude_at(round((t_s - 0.2) * 1e9) - 10 * ms).sigma_azimuth_rad
    assert later > 0.8 * sigmas[1]


def test_the_calibration_reports_the_wash_where_the_height_models_it() -> None:
    from pbvs_companion.sim.calibration_report import calibration_truth

    washed = _pipeline(_config(calibration={"enabled": True}, height={"baro_wash_sigma_m_per_m_s": 0.3}))
    _fly(washed, t_end_s=3.0, fc_velocity_m_s=(1.0, 0.0, 0.0))
    assert washed.calibration is not None
    entry = washed.calibration.entries()["baro_wash_m_per_m_s"]
    # As it stood at the last GNSS report (the height filter has moved on a few samples since).
    assert entry.value == pytest.approx(float(washed.height.kf.x[5, 0]), abs=1e-3)
    assert entry.sigma == pytest.approx(math.sqrt(float(washed.height.kf.P[5, 5])), rel=0.05)
    assert entry.converged is (entry.sigma <= 0.15)
    plain = _pipeline(_config(calibration={"enabled": True}))
    _fly(plain, t_end_s=3.0, fc_velocity_m_s=(1.0, 0.0, 0.0))
    assert plain.calibration is not None
    assert "baro_wash_m_per_m_s" not in plain.calibration.entries()
    assert calibration_truth({"baro_wash_m_per_m_s": 0.2}, [None]) == {"baro_wash_m_per_m_s": 0.2}

"""Scenario files: every built-in validates, paper-field is exactly the issue's, bad files name their keys."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pbvs_companion.errors import ConfigError
from pbvs_companion.model.rotation import camera_in_body
from pbvs_companion.sim.scenario import (
    PACKAGE_SCENARIO_DIR,
    Scenario,
    ServoStepScenario,
    builtin_scenarios,
    load_scenario,
    parse_scenario,
    with_overrides,
)

BUILT_IN = (
    "corridor",
    "corridor-moved",
    "corridor-pairs",
    "field-nomag",
    "field-realistic",
    "field-realistic-rtk",
    "gnss-dropout",
    "gnss-jam",
    "gnss-spoof",
    "orbit",
    "paper-field",
    "paper-sim",
    "servo-step",
)
REPO = Path(__file__).resolve().parents[3]


def test_builtins_are_found():
    assert set(BUILT_IN) <= set(builtin_scenarios())


@pytest.mark.parametrize("name", BUILT_IN)
def test_every_builtin_validates(name):
    scenario = load_scenario(name)
    assert scenario.name == name
    assert scenario.duration_s > 0.0


def _uncommented_keys(lines: list[str]) -> list[str]:
    """Key lines whose block (the key lines just above them) has no comment above it."""
    bad = []
    for n, line in enumerate(lines):
        if not line or line.startswith(("#", "[")):
            continue
        k = n - 1
        while k >= 0 and lines[k] and not lines[k].startswith(("#", "[")):
            k -= 1
        if k >= 0 and lines[k].startswith("[") and k > 0:
            k -= 1  # a comment may stand above the table header instead
        if k < 0 or not lines[k].startswith("#"):
            bad.append(line)
    return bad


@pytest.mark.parametrize("name", BUILT_IN)
def test_every_knob_in_a_builtin_file_is_commented(name):
    lines = [line.strip() for line in (PACKAGE_SCENARIO_DIR / f"{name}.toml").read_text().splitlines()]
    assert _uncommented_keys(lines) == []


def test_the_comment_check_can_fail():
    assert _uncommented_keys(["# about a", "a = 1", "", "[t]", "b = 2"]) == ["b = 2"]


def test_paper_field_file_is_the_default():
    assert load_scenario("paper-field").model_dump() == Scenario().model_dump()


def test_paper_field_is_exactly_the_issue():
    s = load_scenario("paper-field")
    lm = s.origin
    assert (lm.kind, lm.chessboard_cols, lm.chessboard_rows, lm.square_m) == ("chessboard", 9, 7, 0.10)
    assert (lm.lat_deg, lm.lon_deg, lm.alt_m) == (26.054807, 119.198058, 10.0)
    r = s.route
    assert math.hypot(r.start_north_m, r.start_east_m) == pytest.approx(8.0, abs=0.01)
    assert math.degrees(math.atan2(r.start_east_m, r.start_north_m)) == pytest.approx(-135.0)  # south-west
    assert r.start_height_m == 5.0
    assert (r.max_speed_m_s, r.max_accel_m_s2) == (2.0, 1.5)
    p1, p2 = r.waypoints[0], r.waypoints[1]
    assert (p1.north_m, p1.east_m, p1.hover_s) == (6.0, -10.0, 10.0)
    assert (p2.north_m, p2.east_m, p2.hover_s) == (-8.0, 9.0, 10.0)
    assert all(4.0 <= wp.height_m <= 6.0 for wp in r.waypoints)
    assert s.duration_s == 90.0
    d = s.disturbance
    assert (d.shake_amplitude_deg, d.shake_band_hz, d.gust_accel_rms_m_s2) == (2.0, (0.5, 2.0), 0.5)
    g = s.gimbal
    assert (g.rate_limit_deg_s, g.tau_s, g.jitter_pitch_rms_deg, g.jitter_yaw_rms_deg) == (180.0, 0.040, 2.1, 3.3)
    assert g.jitter_band_hz == (3.0, 10.0)
    c = s.camera
    assert (c.width_px, c.height_px, c.frame_rate_hz, c.hfov_deg, c.exposure_ms) == (1920, 1080, 30.0, 50.0, 5.0)
    assert (c.latency_mean_ms, c.latency_jitter_ms, c.noise_sigma_grey, c.motion_blur) == (60.0, 10.0, 3.0, True)
    i = s.imu
    assert (i.rate_hz, i.gyro_white_deg_s, i.gyro_bias_max_deg_s, i.accel_white_m_s2) == (200.0, 0.15, 0.5, 0.05)
    assert (i.accel_vibration_rms_m_s2, i.accel_vibration_band_hz) == (1.5, (40.0, 120.0))
    assert (i.mag_white_pct, i.mag_hard_iron_pct) == (0.5, 1.0)
    b = s.baro
    assert (b.rate_hz, b.white_m, b.random_walk_m, b.random_walk_period_s) == (50.0, 0.15, 0.5, 600.0)
    assert s.mcu_clock.drift_ppm == 50.0
    assert s.mcu_clock.offset_range_s[1] > s.mcu_clock.offset_range_s[0]
    starts = [(seg.start_s, seg.hdop) for seg in s.gnss.profile]
    assert starts[0][0] == 0.0
    assert starts[0][1] < 2.0
    assert starts[1] == (20.0, 15.0)
    assert starts[2][0] == 80.0
    assert starts[2][1] < 2.0


def test_paper_sim_has_no_noise():
    s = load_scenario("paper-sim")
    assert s.origin.kind == "aruco"
    assert s.origin.aruco_side_m == 1.0
    assert s.camera.hfov_deg == 50.0
    zeros = [
        s.disturbance.shake_amplitude_deg,
        s.disturbance.gust_accel_rms_m_s2,
        s.gimbal.jitter_pitch_rms_deg,
        s.gimbal.jitter_yaw_rms_deg,
        s.gimbal.jitter_roll_rms_deg,
        s.camera.noise_sigma_grey,
        s.camera.latency_jitter_ms,
        s.imu.gyro_white_deg_s,
        s.imu.gyro_bias_max_deg_s,
        s.imu.accel_white_m_s2,
        s.imu.accel_vibration_rms_m_s2,
        s.imu.mag_white_pct,
        s.imu.mag_hard_iron_pct,
        s.baro.white_m,
        s.baro.random_walk_m,
    ]
    assert zeros == [0.0] * len(zeros)
    ranges = [math.hypot(wp.north_m, wp.east_m) for wp in s.route.waypoints]
    assert all(13.0 <= r <= 17.0 for r in ranges)


def test_other_builtins_match_their_purpose():
    dropout = load_scenario("gnss-dropout")
    hdops = [seg.hdop for seg in dropout.gnss.profile]
    assert hdops[0] < 2.0
    assert hdops[1] == 15.0
    assert hdops[2] < 2.0
    orbit = load_scenario("orbit")
    assert orbit.route.orbit is not None
    assert orbit.route.orbit.radius_m == 15.0
    servo = load_scenario("servo-step")
    assert servo.servo_step is not None
    assert servo.servo_step.step_px == 100.0
    assert servo.route.waypoints == []


def test_focal_length_from_hfov():
    c = Scenario().camera
    assert c.fx_px == pytest.approx(960.0 / math.tan(math.radians(25.0)))
    assert (c.cx_px, c.cy_px) == (959.5, 539.5)


def test_chessboard_sizes_for_the_daemon_config():
    lm = Scenario().origin
    assert lm.size_m == pytest.approx(0.9)
    assert lm.inner_corners == (8, 6)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


def test_minimal_user_file_takes_paper_field_defaults(tmp_path):
    s = load_scenario(_write(tmp_path, 'name = "mine"\nduration_s = 12.0\n'))
    assert s.name == "mine"
    assert s.duration_s == 12.0
    assert s.camera.hfov_deg == 50.0


@pytest.mark.parametrize(
    ("text", "path", "reason"),
    [
        ("[route]\nmax_speed_m_s = -1\n", "route.max_speed_m_s", "greater than 0"),
        (
            "[[route.waypoints]]\nnorth_m = 1\neast_m = 2\nheight_m = 3\nbogus = 1\n",
            "route.waypoints.0.bogus",
            "unknown key",
        ),
        ("[camera]\nhfov_deg = 200\n", "camera.hfov_deg", "less than 170"),
        ("[[site.landmarks]]\nkind = 'aruco'\n", "site.landmarks.0", "marker_id"),
        ("[[gnss.profile]]\nstart_s = 5\n[[gnss.profile]]\nstart_s = 1\n", "gnss", "increasing"),
        ("[disturbance]\nshake_band_hz = [3.0, 1.0]\n", "disturbance", "shake_band_hz"),
        ("[servo_step]\nat_s = 500\n", "servo_step.at_s", "before duration_s"),
        ("version = 2\n", "version", "version 1"),
        ("whatever = 1\n", "whatever", "unknown key"),
    ],
)
def test_bad_files_name_the_key(tmp_path, text, path, reason):
    with pytest.raises(ConfigError) as info:
        load_scenario(_write(tmp_path, text))
    problems = dict(info.value.problems)
    assert path in problems, problems
    assert reason in problems[path]


def test_every_problem_is_listed(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_scenario(_write(tmp_path, "duration_s = -1\n[imu]\nrate_hz = 0\n"))
    assert {p for p, _ in info.value.problems} == {"duration_s", "imu.rate_hz"}


@pytest.mark.parametrize(
    ("text", "path", "reason"),
    [
        ("[gnss.spoof]\nstart_s = 40\nend_s = 40\n", "gnss.spoof", "gnss.spoof: end_s must be after start_s"),
        ("[gnss.jam]\nstart_s = 50\nend_s = 10\n", "gnss.jam", "gnss.jam: end_s must be after start_s"),
        ("[gnss.jam]\nloss_s = [6.0, 2.0]\n", "gnss.jam", "gnss.jam.loss_s must be [low, high]"),
    ],
)
def test_gnss_attack_windows_must_end_after_they_start(tmp_path, text, path, reason):
    with pytest.raises(ConfigError) as info:
        load_scenario(_write(tmp_path, text))
    assert reason in dict(info.value.problems)[path]


def test_orbit_too_tight_for_the_acceleration_limit(tmp_path):
    text = "[route]\nmax_speed_m_s = 10\nmax_accel_m_s2 = 1\n[route.orbit]\nradius_m = 5\nspeed_m_s = 10\n"
    with pytest.raises(ConfigError) as info:
        load_scenario(_write(tmp_path, text))
    assert "centripetal" in dict(info.value.problems)["route"]


def test_bad_toml_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_scenario(_write(tmp_path, "duration_s = = 3\n"))
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="paper-field") as info:
        load_scenario("no-such-scenario")
    assert info.value.problems[0][0] == "no-such-scenario"


def test_scenario_dir_env_is_searched_first(tmp_path, monkeypatch):
    (tmp_path / "paper-field.toml").write_text('name = "overridden"\n')
    monkeypatch.setenv("PBVS_SCENARIO_DIR", str(tmp_path))
    assert load_scenario("paper-field").name == "overridden"
    monkeypatch.delenv("PBVS_SCENARIO_DIR")
    assert load_scenario("paper-field").name == "paper-field"


def test_overrides_are_validated():
    s = with_overrides(load_scenario("servo-step"), duration_s=30.0, seed=4)
    assert (s.duration_s, s.seed) == (30.0, 4)
    with pytest.raises(ConfigError) as info:
        with_overrides(load_scenario("servo-step"), duration_s=3.0)
    assert "servo_step.at_s" in dict(info.value.problems)


def test_config_scenarios_readme_points_to_the_package():
    assert "pbvs_companion/sim/scenarios" in (REPO / "config" / "scenarios" / "README.md").read_text()


@pytest.mark.parametrize(("direction_deg", "joint_pitch_deg"), [(0.0, -32.0), (90.0, -60.0), (-135.0, -10.0)])
def test_servo_kick_moves_the_landmark_by_the_step(direction_deg, joint_pitch_deg):
    step = ServoStepScenario(step_px=100.0, direction_deg=direction_deg)
    fx = fy = 2000.0
    pitch = math.radians(joint_pitch_deg)
    d_yaw, d_pitch = step.joint_kick_rad(fx, fy, pitch)
    R_bc0 = camera_in_body(0.0, pitch, 0.0)
    R_bc1 = camera_in_body(d_yaw, pitch + d_pitch, 0.0)
    landmark_b = R_bc0 @ np.array([0.0, 0.0, 1.0])  # on the optical axis before the kick
    seen = R_bc1.T @ landmark_b
    du, dv = fx * seen[0] / seen[2], fy * seen[1] / seen[2]
    expected = step.step_uv_px
    assert du == pytest.approx(expected[0], abs=3.0)
    assert dv == pytest.approx(expected[1], abs=3.0)


@pytest.mark.parametrize("name", BUILT_IN)
def test_daemon_sections_make_a_valid_daemon_config(name):
    import tomllib

    from pbvs_companion.config import parse_config
    from pbvs_companion.sim.field_errors import draw_field_errors
    from pbvs_companion.sim.scenario import daemon_sections

    scenario = load_scenario(name)
    data = tomllib.loads((REPO / "config" / "sim.toml").read_text())
    for key, table in daemon_sections(scenario).items():
        data[key] = {**data.get(key, {}), **table}
    config = parse_config(data)
    # The daemon's focal length is the lens's, off by the scenario's drawn calibration error (0 in most).
    focal_error = draw_field_errors(scenario).focal_error_fraction
    assert config.camera.fx_px == pytest.approx(scenario.camera.fx_px * (1.0 + focal_error))
    assert config.site.landmarks[0].kind == scenario.origin.kind
    assert config.site.landmarks[0].size_m == pytest.approx(scenario.origin.size_m)
    assert config.vision.detector == scenario.origin.kind
    assert config.site.declination.date == scenario.site.date


@pytest.mark.parametrize("direction_deg", [0.0, 90.0, -150.0])
def test_servo_step_world_knocks_the_joints_so_the_landmark_jumps_by_the_step(direction_deg):
    from pbvs_companion.sim.gimbal_sensors import BodyState, camera_kinematics
    from pbvs_companion.sim.runner import _World

    data = load_scenario("servo-step").model_dump()
    data["servo_step"]["direction_deg"] = direction_deg
    scenario = parse_scenario(data)
    step = scenario.servo_step
    world = _World(scenario)
    assert world.jitter(step.at_s - 0.01) == pytest.approx((0.0, 0.0, 0.0))
    # The gyro sees the knock: its rate integrates to the turn.
    t = np.linspace(step.at_s, step.at_s + step.kick_s, 201)
    rates = np.array([world.jitter_rate(x) for x in t])
    turn = np.array(world.jitter(step.at_s + step.kick_s))
    assert np.trapezoid(rates, t, axis=0) == pytest.approx(turn, abs=1e-5)
    # Joints aimed at the landmark before the knock: after it the landmark sits step_px off.
    v = world.vehicle.state(step.at_s, geodetic=False)
    camera_n = np.asarray(v.position_ned_m) + v.R_nb @ world.lever_arm_b
    to_b = v.R_nb.T @ -camera_n
    aim = np.array([math.atan2(to_b[1], to_b[0]), -math.atan2(to_b[2], math.hypot(to_b[0], to_b[1])), 0.0])
    cam = scenario.camera
    body = BodyState(v.R_nb, np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0)
    for joints, expected in ((aim, (0.0, 0.0)), (aim + turn, step.step_uv_px)):
        R_nc, _ = camera_kinematics(body, joints, np.zeros(3))
        seen = R_nc.T @ -camera_n
        du, dv = cam.fx_px * seen[0] / seen[2], cam.fy_px * seen[1] / seen[2]
        assert (du, dv) == pytest.approx(expected, abs=3.0)

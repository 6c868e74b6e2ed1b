"""Scenario keys for a map: landmarks by metres from landmark 0, a survey error, the corridor and its report."""

from __future__ import annotations

import numpy as np
import pytest

from pbvs_companion.errors import ConfigError
from pbvs_companion.model.geodesy import local_ne_m
from pbvs_companion.sim.scenario import daemon_sections, load_scenario, parse_scenario


def test_the_corridor_lays_its_markers_every_30_m_alternately_left_and_right() -> None:
    scenario = load_scenario("corridor")
    origin = scenario.origin
    ne = np.array(
        [local_ne_m(origin.lat_deg, origin.lon_deg, lm.lat_deg, lm.lon_deg) for lm in scenario.site.landmarks]
    )
    assert ne[:, 0] == pytest.approx(30.0 * np.arange(7), abs=1e-6)
    track_east_m = scenario.route.start_east_m
    assert ne[:, 1] - track_east_m == pytest.approx([-5.0, 5.0] * 3 + [-5.0], abs=1e-6)
    assert {lm.aruco_side_m for lm in scenario.site.landmarks} == {0.5}
    assert scenario.route.waypoints[-1].north_m - scenario.route.start_north_m == 200.0
    assert scenario.route.max_speed_m_s == 3.0
    degraded = [seg for seg in scenario.gnss.profile if seg.hdop > 5.0]
    assert degraded[0].start_s == 15.0


def test_corridor_pairs_lays_pairs_4_m_apart_every_40_m() -> None:
    scenario = load_scenario("corridor-pairs")
    origin = scenario.origin
    ne = np.array(
        [local_ne_m(origin.lat_deg, origin.lon_deg, lm.lat_deg, lm.lon_deg) for lm in scenario.site.landmarks]
    )
    pairs = ne.reshape(-1, 2, 2)
    assert np.linalg.norm(pairs[:, 1] - pairs[:, 0], axis=1) == pytest.approx([4.0] * 5, abs=1e-6)
    assert np.diff(pairs.mean(axis=1)[:, 0]) == pytest.approx([40.0] * 4, abs=1e-6)
    assert pairs[:, 0, 1] - scenario.route.start_east_m == pytest.approx([-5.0, 5.0, -5.0, 5.0, -5.0], abs=1e-6)
    assert scenario.route.waypoints[-1].north_m - scenario.route.start_north_m == 200.0


def test_corridor_pairs_flies_without_a_magnetometer_and_shows_each_pair_in_one_frame() -> None:
    import math

    from pbvs_companion.config import parse_config
    from pbvs_companion.daemon.startup import intrinsics_from_config
    from pbvs_companion.model.camera import project_point
    from pbvs_companion.model.rotation import camera_to_ned

    scenario = load_scenario("corridor-pairs")
    sections = daemon_sections(scenario)
    assert sections["estimation"]["attitude"]["magnetometer"] is False
    assert parse_config({"version": 1, **sections}).estimation.resection.enabled
    intrinsics = intrinsics_from_config(parse_config({"version": 1, **sections}))
    origin = scenario.origin
    ne = np.array(
        [local_ne_m(origin.lat_deg, origin.lon_deg, lm.lat_deg, lm.lon_deg) for lm in scenario.site.landmarks]
    )
    for pair in ne.reshape(-1, 2, 2):
        # From the track 10 m before the pair's middle, at 8 m, aimed at that middle: both in the frame.
        middle = pair.mean(axis=0)
        camera = np.array([middle[0] - 10.0, scenario.route.start_east_m, -8.0])
        aim = np.array([middle[0], middle[1], 0.0]) - camera
        R_nc = camera_to_ned(0.0, math.atan2(math.hypot(aim[0], aim[1]), aim[2]), math.atan2(aim[1], aim[0]))
        for marker in pair:
            u, v = project_point(R_nc.T @ (np.array([marker[0], marker[1], 0.0]) - camera), intrinsics)
            assert 0.0 <= u < scenario.camera.width_px
            assert 0.0 <= v < scenario.camera.height_px


def test_corridor_moved_tells_the_daemon_marker_3_is_5_m_from_where_it_lies() -> None:
    scenario = load_scenario("corridor-moved")
    origin = scenario.origin
    told = daemon_sections(scenario)["site"]["landmarks"]
    for lm, survey in zip(scenario.site.landmarks, told, strict=True):
        truth_ne = np.array(local_ne_m(origin.lat_deg, origin.lon_deg, lm.lat_deg, lm.lon_deg))
        told_ne = np.array(local_ne_m(origin.lat_deg, origin.lon_deg, survey["lat_deg"], survey["lon_deg"]))
        expected_m = 5.0 if lm.marker_id == 3 else 0.0
        assert np.linalg.norm(truth_ne - told_ne) == pytest.approx(expected_m, abs=1e-6)


def _site(**second) -> dict:
    return {
        "site": {
            "landmarks": [
                {"kind": "aruco", "marker_id": 0},
                {"kind": "aruco", "marker_id": 1, "north_m": 30.0, "east_m": 10.0, **second},
            ]
        }
    }


def test_a_survey_error_is_what_the_daemon_is_told_not_where_the_marker_is() -> None:
    scenario = parse_scenario(_site(survey_error_north_m=5.0))
    truth = scenario.site.landmarks[1]
    told = daemon_sections(scenario)["site"]["landmarks"][1]
    origin = scenario.origin
    assert local_ne_m(origin.lat_deg, origin.lon_deg, truth.lat_deg, truth.lon_deg) == pytest.approx((30.0, 10.0))
    assert local_ne_m(origin.lat_deg, origin.lon_deg, told["lat_deg"], told["lon_deg"]) == pytest.approx((35.0, 10.0))
    exact = daemon_sections(parse_scenario(_site()))["site"]["landmarks"][1]
    assert (exact["lat_deg"], exact["lon_deg"]) == (truth.lat_deg, truth.lon_deg)


def test_landmark_0_is_the_origin_and_takes_no_offset() -> None:
    data = _site()
    data["site"]["landmarks"][0]["north_m"] = 3.0
    with pytest.raises(ConfigError) as exc:
        parse_scenario(data)
    assert "landmark 0 is the origin" in str(exc.value)
    data = _site(north_m="far")
    with pytest.raises(ConfigError) as exc:
        parse_scenario(data)
    assert "site.landmarks.1.north_m" in str(exc.value)
